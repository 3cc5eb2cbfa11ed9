"""The checks a value-function query puts its inputs through before the network sees them.

Shapes, numeric and finite values within float32's range, β in the trained range, states in the
trained box and τ in [0, T], each refused with an error that names the argument (or, where the
query's :class:`~filters.model.query_options.QueryOptions` ask for it, β or the states clamped).
One state, the path a filter takes at every step, is checked on Python floats first, which is
several times cheaper than the array checks for one row.

A value a few float32 steps beyond a bound counts as on it and is moved onto it
(:func:`edge_tolerance`): a state or β that lies on the box edge but was stored or computed in
float32 (1.0000001 for a bound of 1.0) is the edge, not a state outside the box.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from filters.model.query_options import QueryOptions
from safe_envs.systems import ControlAffineSystem

__all__ = ["EDGE_ULPS", "FLOAT32_LIMIT", "RANGE_TOLERANCE", "QueryChecks", "edge_tolerance", "float_array"]

#: the largest magnitude a state may have: the network computes in float32
FLOAT32_LIMIT = 3.0e38
#: the least distance beyond a bound that still counts as on it (a bound of 0 is exact in float32)
RANGE_TOLERANCE = 1e-9
#: how many float32 steps (ulps, at the bound's magnitude) beyond a bound still count as on it
EDGE_ULPS = 2.0


def edge_tolerance(bounds: np.ndarray | float) -> np.ndarray:
    """How far beyond each (finite) bound a value may lie and still count as on it: two float32
    ulps at the bound's magnitude, at least :data:`RANGE_TOLERANCE`.

    Why two: rounding a float64 bound to float32 moves it by at most half a float32 ulp at that
    magnitude, and one float32 operation on a value at the edge (a clip, an integration step)
    by at most one more; a value further out than that is not the edge in float32's rounding but
    a state beyond it, and stays refused.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32's range: RANGE_TOLERANCE (fmax skips NaN)
        magnitude = np.abs(np.asarray(bounds, dtype=np.float64)).astype(np.float32)
        return np.fmax(EDGE_ULPS * np.spacing(magnitude).astype(np.float64), RANGE_TOLERANCE)


def float_array(name: str, values: Any) -> np.ndarray:
    """``values`` as a float64 array, or an error that names the argument."""
    if isinstance(values, (str, bytes)):
        raise TypeError(f"{name} must be numeric, got a string")
    try:
        array = np.asarray(values)
    except ValueError:
        raise ValueError(f"{name} must be a rectangular array (a ragged list was given)") from None
    if np.iscomplexobj(array):
        raise TypeError(f"{name} must be real, got complex values")
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
        raise TypeError(f"{name} must be numeric, got an array of {array.dtype}")
    return array.astype(np.float64, copy=False)


class QueryChecks:
    """The input checks of the queries on one system's value function, with the trained ranges
    computed once, as arrays and as Python floats.

    ``box_low``/``box_high`` bound the trained box (periodic coordinates are unbounded) and
    ``state_low``/``state_high`` the states a query accepts: the box widened at each bound by
    :func:`edge_tolerance`. Likewise ``beta_low``/``beta_high`` for β (the trained range is the
    system's ``beta_low``/``beta_high``) and ``horizon_tolerance`` for τ. A value between the two
    is moved onto the bound before the query.
    """

    def __init__(self, system: ControlAffineSystem):
        self.system = system
        self.horizon = float(system.horizon)
        # τ is the difference of times of magnitude ≤ T: its rounding is at T's scale at both ends
        self.horizon_tolerance = float(edge_tolerance(self.horizon))
        self.beta_low = system.beta_low - edge_tolerance(system.beta_low)
        self.beta_high = system.beta_high + edge_tolerance(system.beta_high)
        linear = np.array([i not in system.periodic_dims for i in range(system.state_dim)])
        self.box_low = np.where(linear, system.state_low, -np.inf)
        self.box_high = np.where(linear, system.state_high, np.inf)
        self.state_low = np.where(linear, system.state_low - edge_tolerance(system.state_low), -np.inf)
        self.state_high = np.where(linear, system.state_high + edge_tolerance(system.state_high), np.inf)
        # the one-state path tests the trained range itself: β on the tolerance band goes through
        # the general checks, which move it onto the range
        self.param_low_list, self.param_high_list = system.beta_low.tolist(), system.beta_high.tolist()
        self.state_low_list, self.state_high_list = self.state_low.tolist(), self.state_high.tolist()

    def prepare(
        self, states: Any, params: Any, horizon: Any, options: QueryOptions
    ) -> tuple[np.ndarray, float | np.ndarray, np.ndarray]:
        """Checked float64 (wrapped states (N, n), τ, params (N, p)) under ``options``; cheap for
        one state, it runs every step."""
        system = self.system
        if not (type(states) is np.ndarray and states.dtype == np.float64):
            states = float_array("states", states)
        if not (type(params) is np.ndarray and params.dtype == np.float64):
            params = float_array("params", params)
        n = system.state_dim
        if states.ndim != 2 or states.shape[1] != n:
            raise ValueError(f"states must have shape (N, {n}) ({', '.join(system.state_names)}), got {states.shape}")
        params = self.shaped_params(params, states.shape[0])
        # one state (the per-step path) is checked on Python floats first; anything it does not pass
        # (NaN, β out of range, ...) goes through the general checks, which raise or clamp
        if not (states.shape[0] == 1 and self.one_state_is_plain(states, params)):
            params = self.checked_values(states, params, options.clamp_beta)
        states = self.placed_states(states, options)
        return states, self.check_horizon(horizon, states.shape[0]), params

    def placed_states(self, states: np.ndarray, options: QueryOptions) -> np.ndarray:
        """Finite float64 states (N, n) wrapped, then checked against the trained box under
        ``options`` (refused, clamped, or left where they extrapolate)."""
        states = self.system.wrap_state(states)
        if options.outside_states == "extrapolate":
            return states
        return self.checked_domain(states, options.outside_states)

    def shaped_params(self, params: np.ndarray, count: int) -> np.ndarray:
        """float64 β of shape (p,) or (count, p) as (count, p), or an error that names the shapes."""
        p = self.system.beta_dim
        if params.ndim == 1:
            if params.shape[0] != p:
                raise ValueError(
                    f"params must have shape ({p},) or (N, {p}) ({', '.join(self.system.beta_names)}), "
                    f"got {params.shape}"
                )
            return np.broadcast_to(params, (count, p))
        if params.ndim != 2 or params.shape[1] != p or params.shape[0] != count:
            raise ValueError(f"params must have shape ({p},) or ({count}, {p}), got {params.shape}")
        return params

    def prepare_params(self, params: Any, count: int, options: QueryOptions) -> np.ndarray:
        """β alone, checked for ``count`` states as :meth:`prepare` checks it: float64 (count, p)."""
        if not (type(params) is np.ndarray and params.dtype == np.float64):
            params = float_array("params", params)
        params = self.shaped_params(params, count)
        if count == 1 and self.one_param_is_plain(params):
            return params
        return self.checked_beta(params, options.clamp_beta)

    def checked_values(self, states: np.ndarray, params: np.ndarray, clamp_beta: bool) -> np.ndarray:
        """The general value checks (finite, in float32's range, β in the trained range): raise, or
        return β clamped where ``clamp_beta`` (β within :func:`edge_tolerance` of the range: always)."""
        if states.size and not np.abs(states).max() <= FLOAT32_LIMIT:  # False for NaN too
            if not np.isfinite(states).all():
                raise ValueError("states contain NaN or infinite values")
            raise ValueError("states beyond float32's range (the network computes in float32)")
        return self.checked_beta(params, clamp_beta)

    def checked_beta(self, params: np.ndarray, clamp_beta: bool) -> np.ndarray:
        """β's part of :meth:`checked_values`: finite and in the trained range, or clamped onto it."""
        system = self.system
        inside = (params >= system.beta_low) & (params <= system.beta_high)  # False for NaN too: one pass
        if not inside.all():
            if not np.isfinite(params).all():
                raise ValueError("params contain NaN or infinite values")
            if not clamp_beta:
                outside = (params < self.beta_low) | (params > self.beta_high)
                if outside.any():
                    row, column = (int(i) for i in np.argwhere(outside)[0])
                    raise ValueError(
                        f"parameter {system.beta_names[column]}={params[row, column]:.9g} is outside the trained "
                        f"range [{system.beta_low[column]:g}, {system.beta_high[column]:g}]; "
                        "query through with_options(clamp_beta=True) to clamp"
                    )
            params = np.clip(params, system.beta_low, system.beta_high)
        return params

    def one_state_is_plain(self, states: np.ndarray, params: np.ndarray) -> bool:
        """Whether one state (1, n) and its β (1, p) need nothing from the general checks: finite,
        within float32's range, β inside the trained range (False sends them through the
        general checks, which raise or clamp)."""
        limit = FLOAT32_LIMIT
        if not all(-limit <= v <= limit for v in states[0].tolist()):  # False for NaN too
            return False
        return self.one_param_is_plain(params)

    def one_param_is_plain(self, params: np.ndarray) -> bool:
        """Whether one β (1, p) lies inside the trained range (False for NaN too)."""
        return all(
            low <= b <= high
            for b, low, high in zip(params[0].tolist(), self.param_low_list, self.param_high_list, strict=True)
        )

    def checked_domain(self, states: np.ndarray, outside_states: str) -> np.ndarray:
        """States beyond the trained box (non-periodic coordinates) raise, or are clamped to it;
        states within :func:`edge_tolerance` of it are moved onto it in either case."""
        outside = (states < self.box_low) | (states > self.box_high)
        if not outside.any():
            return states
        if outside_states == "raise":
            beyond = (states < self.state_low) | (states > self.state_high)
            if beyond.any():
                system = self.system
                row, column = (int(i) for i in np.argwhere(beyond)[0])
                raise ValueError(
                    f"state {system.state_names[column]}={states[row, column]:.9g} is outside the trained box "
                    f"[{system.state_low[column]:g}, {system.state_high[column]:g}]; query through "
                    "with_options(outside_states='clamp') to clamp it to the box, or 'extrapolate' to use the "
                    "network beyond it"
                )
        return np.clip(states, self.box_low, self.box_high)

    def check_horizon(self, horizon: Any, count: int | None = None) -> float | np.ndarray:
        """The time-to-go τ a query uses: the model's horizon for None, else ``horizon`` checked
        to be a number in [0, T], or, where ``count`` states are queried, an array of ``count``
        such numbers (one time-to-go per state)."""
        if horizon is None:
            return self.horizon
        if isinstance(horizon, (bool, str, bytes)):
            raise TypeError(f"horizon must be a number (the time-to-go in s), got {horizon!r}")
        # τ within horizon_tolerance of [0, T] (float32 rounding of a time) is moved onto it
        low, high = -self.horizon_tolerance, self.horizon + self.horizon_tolerance
        if np.ndim(horizon) == 0:
            tau = float(horizon)
            if not (0.0 <= tau <= self.horizon):  # False for NaN too
                if not (low <= tau <= high):
                    raise ValueError(f"horizon {tau:.9g} is outside the trained range [0, {self.horizon:g}]")
                tau = min(max(tau, 0.0), self.horizon)
            return tau
        tau = float_array("horizon", horizon)
        if count is None or tau.shape != (count,):
            expected = "a number" if count is None else f"a number or an array of shape ({count},), one per state"
            raise TypeError(f"horizon must be {expected}, got shape {tau.shape}")
        if not np.all((tau >= 0.0) & (tau <= self.horizon)):
            outside = ~((tau >= low) & (tau <= high))
            if np.any(outside):
                raise ValueError(
                    f"horizon {tau[np.argmax(outside)]:.9g} is outside the trained range [0, {self.horizon:g}]"
                )
            tau = np.clip(tau, 0.0, self.horizon)
        return tau
