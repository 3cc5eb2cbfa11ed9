"""Read-only views of one sub-env of a native vector env, with a single env core's attribute names.

A policy written for single-env cores (``(cores, observations) → actions``, reading e.g.
``core.robot`` or ``core.turn_bound()``) runs on a vector env through :func:`row_views`: view j
answers for sub-env ``rows[j]``.

- The state fields (``ParamVectorEnv.state_fields``, and ``steps``) are read from the vector
  env's arrays: a copy of the row, marked read-only (a view cannot change the env, and a value
  kept from an earlier step does not change under it), or a Python float/bool as the single env
  holds it.
- Anything else (``safety_state()``, ``turn_bound()``, ``time``, ``action_space``, ``system``,
  constants of the env) is the single env's, loaded with the sub-env's state first
  (:meth:`ParamVectorEnv.load_single_env`); a method loads it again when it is called.

One view costs a Python attribute look-up per read, as a single env core does: the batched task
policies (:mod:`safe_envs.vector.task_policies`) read whole columns instead.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["RowView", "row_views"]


class RowView:
    """Sub-env ``row`` of ``env`` (a :class:`~safe_envs.vector.ParamVectorEnv`), read like its single env core."""

    __slots__ = ("_env", "_row")

    def __init__(self, env: Any, row: int):
        object.__setattr__(self, "_env", env)
        object.__setattr__(self, "_row", int(row))

    @property
    def unwrapped(self) -> RowView:
        """The view itself (a core's ``unwrapped`` is the core)."""
        return self

    def __getattr__(self, name: str) -> Any:
        if name in RowView.__slots__ or name.startswith("__"):  # not set yet (a copy being made)
            raise AttributeError(name)
        env, row = self._env, self._row
        if name in env.state_fields or name == "steps":
            value = getattr(env, name)[row]
            if np.ndim(value) == 0:
                if name == "steps":
                    return int(value)
                return bool(value) if name in env.bool_fields else float(value)
            value = value.copy()
            value.flags.writeable = False
            return value
        value = getattr(env.load_single_env(row), name)
        if callable(value) and hasattr(value, "__self__"):  # a method of the single env
            return _method_of_row(env, row, name)
        if isinstance(value, np.ndarray):
            value = value.copy()
            value.flags.writeable = False
        return value

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"a view of sub-env {self._row} is read-only; it cannot set {name!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        return RowView, (self._env, self._row)

    def __repr__(self) -> str:
        return f"RowView({type(self._env).__name__}, row={self._row})"


def _method_of_row(env: Any, row: int, name: str) -> Callable[..., Any]:
    def method(*args: Any, **kwargs: Any) -> Any:
        return getattr(env.load_single_env(row), name)(*args, **kwargs)

    method.__name__ = name
    return method


def row_views(env: Any, rows: np.ndarray | None = None) -> list[RowView]:
    """Views of the sub-envs ``rows`` of ``env`` (all of them by default), in that order."""
    rows = np.arange(env.num_envs) if rows is None else np.asarray(rows)
    return [RowView(env, int(row)) for row in rows]
