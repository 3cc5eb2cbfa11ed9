"""Names of release 0.1 kept through 0.2 as aliases of their new names; they go in 0.3.

β has one public name, ``beta``, everywhere: the envs' ``beta`` and ``nominal_beta``, a system's
``beta_names``, ``beta_bounds`` and ``nominal_beta``, a value function's ``beta_names`` and its
queries' ``beta`` argument, the filter's ``beta_used`` and ``planning_beta``. Each old name still
works and warns with a :class:`DeprecationWarning` that names the new one.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any

REMOVAL = "0.3"


def warn_renamed(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn that ``old`` is the 0.1 name of ``new``."""
    warnings.warn(
        f"{old} is deprecated and will be removed in {REMOVAL}: use {new}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def renamed_attribute(old: str, new: str) -> property:
    """A property ``old`` that reads and writes ``new``, with a deprecation warning."""

    def read(self: Any) -> Any:
        warn_renamed(f"{type(self).__name__}.{old}", new)
        return getattr(self, new)

    def write(self: Any, value: Any) -> None:
        warn_renamed(f"{type(self).__name__}.{old}", new)
        setattr(self, new, value)

    return property(read, write, doc=f"Deprecated name of ``{new}`` (removed in {REMOVAL}).")


def renamed_method(old: str, new: str) -> Callable[..., Any]:
    """A method ``old`` that calls ``new`` (looked up on the instance, so overrides of ``new`` count)."""

    def method(self: Any, *args: Any, **kwargs: Any) -> Any:
        warn_renamed(f"{type(self).__name__}.{old}()", f"{new}()")
        return getattr(self, new)(*args, **kwargs)

    method.__name__ = old
    method.__doc__ = f"Deprecated name of :meth:`{new}` (removed in {REMOVAL})."
    return method


def renamed_keywords(**renames: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Accept the 0.1 keyword names ``old=new`` of a function's arguments, with a warning."""

    old_names = frozenset(renames)

    def decorate(function: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if old_names.isdisjoint(kwargs):  # the common call (value queries every step): one set test
                return function(*args, **kwargs)
            for old, new in renames.items():
                if old in kwargs:
                    if new in kwargs:
                        raise TypeError(f"{function.__qualname__}() got both {old}= and {new}=: give {new}= only")
                    warn_renamed(f"{function.__qualname__}({old}=...)", f"{new}=")
                    kwargs[new] = kwargs.pop(old)
            return function(*args, **kwargs)

        return wrapper

    return decorate


def adopt_renamed_class_attributes(cls: type, renames: dict[str, str]) -> None:
    """For a subclass written with the 0.1 class attribute names (a plugin system's
    ``param_names = (...)``): copy each to its new name, with a warning."""
    for old, new in renames.items():
        if old in cls.__dict__ and new not in cls.__dict__:
            warn_renamed(f"{cls.__name__}.{old}", new, stacklevel=5)  # the class statement
            setattr(cls, new, cls.__dict__[old])
