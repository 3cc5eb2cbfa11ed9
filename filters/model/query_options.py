"""What a value-function query does with inputs outside the ranges the model was trained on.

One frozen :class:`QueryOptions` holds the choices that every query method would otherwise take
as keyword arguments (as hj_reachability passes one frozen ``SolverSettings``);
``ValueFunction.with_options`` binds a set of them to a view of the value function.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from safe_envs.deprecation import warn_renamed

__all__ = ["OUTSIDE_STATES", "OutsideStates", "QueryOptions"]

OutsideStates = Literal["raise", "clamp", "extrapolate"]
#: what a query does with states beyond the trained box: refuse (default), clamp them to it, or
#: use the network beyond it (the closed-loop tools do, and flag it)
OUTSIDE_STATES: tuple[str, ...] = ("raise", "clamp", "extrapolate")


@dataclasses.dataclass(frozen=True)
class QueryOptions:
    """How a query treats β outside the trained range and states beyond the trained box.

    ``clamp_beta``: clamp β to the trained range (False: such a β raises a ValueError).
    ``outside_states``: for states whose non-periodic coordinates lie beyond the trained box,
    ``"raise"`` a ValueError, ``"clamp"`` them to the box, or ``"extrapolate"`` (use the network
    beyond it). Checked on construction, so a query never meets a bad option.

    Either way, a value within float32's rounding of its bound (two float32 steps at the bound's
    magnitude, :func:`filters.model.query_checks.edge_tolerance`) counts as on the bound and is
    moved onto it: a state on the box's edge stored in float32 is the edge, not beyond it (with
    ``"extrapolate"`` the states pass as they are).
    """

    clamp_beta: bool = False
    outside_states: OutsideStates = "raise"

    def __post_init__(self) -> None:
        if not isinstance(self.clamp_beta, (bool, np.bool_)):
            raise TypeError(f"clamp_beta must be True or False, got {self.clamp_beta!r}")
        object.__setattr__(self, "clamp_beta", bool(self.clamp_beta))
        if not isinstance(self.outside_states, str) or self.outside_states not in OUTSIDE_STATES:
            raise ValueError(f"outside_states must be one of {OUTSIDE_STATES}, got {self.outside_states!r}")

    def replace(self, **changes: Any) -> QueryOptions:
        """These options with ``changes`` applied (checked like a new QueryOptions); 0.1's
        ``clamp_params`` is taken as ``clamp_beta``, with a DeprecationWarning."""
        changes = renamed_option_names(changes)
        names = tuple(field.name for field in dataclasses.fields(self))
        unknown = [name for name in changes if name not in names]
        if unknown:
            raise TypeError(f"unknown query option {unknown[0]!r}; the options are {names}")
        return dataclasses.replace(self, **changes)


def renamed_option_names(changes: dict[str, Any]) -> dict[str, Any]:
    """``changes`` with 0.1's option name ``clamp_params`` as ``clamp_beta`` (with a warning)."""
    if "clamp_params" not in changes:
        return changes
    if "clamp_beta" in changes:
        raise TypeError("got both clamp_params= and clamp_beta=: give clamp_beta= only")
    warn_renamed("clamp_params=", "clamp_beta=", stacklevel=4)
    return {("clamp_beta" if name == "clamp_params" else name): value for name, value in changes.items()}
