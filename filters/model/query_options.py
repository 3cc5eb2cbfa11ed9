"""What a value-function query does with inputs outside the ranges the model was trained on.

One frozen :class:`QueryOptions` holds the choices that every query method would otherwise take
as keyword arguments (as hj_reachability passes one frozen ``SolverSettings``);
``ValueFunction.with_options`` binds a set of them to a view of the value function.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

__all__ = ["OUTSIDE_STATES", "OutsideStates", "QueryOptions"]

OutsideStates = Literal["raise", "clamp", "extrapolate"]
#: what a query does with states beyond the trained box: refuse (default), clamp them to it, or
#: use the network beyond it (the closed-loop tools do, and flag it)
OUTSIDE_STATES: tuple[str, ...] = ("raise", "clamp", "extrapolate")


@dataclasses.dataclass(frozen=True)
class QueryOptions:
    """How a query treats β outside the trained range and states beyond the trained box.

    ``clamp_params``: clamp β to the trained range (False: such a β raises a ValueError).
    ``outside_states``: for states whose non-periodic coordinates lie beyond the trained box,
    ``"raise"`` a ValueError, ``"clamp"`` them to the box, or ``"extrapolate"`` (use the network
    beyond it). Checked on construction, so a query never meets a bad option.

    Either way, a value within float32's rounding of its bound (two float32 steps at the bound's
    magnitude, :func:`filters.model.query_checks.edge_tolerance`) counts as on the bound and is
    moved onto it: a state on the box's edge stored in float32 is the edge, not beyond it (with
    ``"extrapolate"`` the states pass as they are).
    """

    clamp_params: bool = False
    outside_states: OutsideStates = "raise"

    def __post_init__(self) -> None:
        if not isinstance(self.clamp_params, (bool, np.bool_)):
            raise TypeError(f"clamp_params must be True or False, got {self.clamp_params!r}")
        object.__setattr__(self, "clamp_params", bool(self.clamp_params))
        if not isinstance(self.outside_states, str) or self.outside_states not in OUTSIDE_STATES:
            raise ValueError(f"outside_states must be one of {OUTSIDE_STATES}, got {self.outside_states!r}")

    def replace(self, **changes: Any) -> QueryOptions:
        """These options with ``changes`` applied (checked like a new QueryOptions)."""
        names = tuple(field.name for field in dataclasses.fields(self))
        unknown = [name for name in changes if name not in names]
        if unknown:
            raise TypeError(f"unknown query option {unknown[0]!r}; the options are {names}")
        return dataclasses.replace(self, **changes)
