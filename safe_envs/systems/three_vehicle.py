"""Three Dubins cars: two evaders avoid a pursuer and each other; β sets the collision radii."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safe_envs.systems.base import Array, ControlAffineSystem, constant_bound
from safe_envs.systems.sets import Box, euclidean_norm
from safe_envs.systems.xp import array_namespace

#: the cars of each pair, in the order of ``pairwise_distances`` (e1e2, e1p, e2p)
PAIR_FIRST = np.array([0, 0, 1])
PAIR_SECOND = np.array([1, 2, 2])


@dataclass(eq=False)
class ThreeVehicle(ControlAffineSystem):
    """State (x_e1, y_e1, θ_e1, x_e2, y_e2, θ_e2, x_p, y_p, θ_p): absolute poses.

    Each car: ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω, |ω| ≤ 1.1. The evaders' turn rates are the
    control, the pursuer's the disturbance. β = (β_e1e2, β_e1p, β_e2p) ∈ [−1, 1]³ sets the
    radii R_ij = 0.1875 β_ij + 0.3125, and l = min over pairs of ‖p_i − p_j‖ − R_ij.
    """

    name = "three_vehicle"
    state_names = ("x_e1", "y_e1", "theta_e1", "x_e2", "y_e2", "theta_e2", "x_p", "y_p", "theta_p")
    beta_names = ("beta_e1e2", "beta_e1p", "beta_e2p")
    control_names = ("evader1_turn_rate", "evader2_turn_rate")
    disturbance_names = ("pursuer_turn_rate",)
    state_bounds = ((-1.0, 1.0), (-1.0, 1.0), (-math.pi, math.pi)) * 3
    beta_bounds = ((-1.0, 1.0),) * 3
    nominal_beta = (0.0, 0.0, 0.0)
    periodic_dims = (2, 5, 8)
    problem = "avoid"

    speed: float = 0.6
    max_turn_rate: float = 1.1
    radius_slope: float = 0.1875
    radius_offset: float = 0.3125
    tube_horizon: float = 2.0
    """T (s). The tube must converge within it for a filter to keep whole episodes safe: at 1 s it
    still grows by ~0.4 % of the state box per 0.1 s, at 2 s by well under 0.1 %
    (benchmarks/tube_convergence.py). The shipped 2 s model continues the 1 s one in time
    (time-marching), which it keeps as its terminal model."""

    def __post_init__(self) -> None:
        self.horizon = float(self.tube_horizon)
        self.control_set = Box(
            low=constant_bound(-self.max_turn_rate, 2), high=constant_bound(self.max_turn_rate, 2), dim=2
        )
        self.disturbance_set = Box(
            low=constant_bound(-self.max_turn_rate), high=constant_bound(self.max_turn_rate), dim=1
        )

    def canonical_state(self, state: Array) -> Array:
        """Poses relative to the midpoint of the closest pair (f and l depend on relative positions
        only), with positions beyond the box projected onto it (numpy, (..., 9)).

        The closest pair, the one that matters first, is always seen as it is while it lies within
        2 m (the box's width). A projection onto a convex set never increases a distance, so no
        pair looks farther apart than it is; a projected car stays at least 1 − d/2 from each
        car of a closest pair d apart, so it cannot land on one of them. (Centring on the
        centroid instead could project two close cars far from the third onto one corner.)
        """
        wrapped = np.asarray(self.wrap_state(np.asarray(state, dtype=np.float64)))
        positions = np.stack([wrapped[..., 0::3], wrapped[..., 1::3]], axis=-1)  # (..., 3 cars, 2)
        closest = np.argmin(self.pairwise_distances(wrapped), axis=-1)[..., None, None]  # pair index
        first = np.take_along_axis(positions, PAIR_FIRST[closest], axis=-2)
        second = np.take_along_axis(positions, PAIR_SECOND[closest], axis=-2)
        bound = self.state_bounds[0][1]
        relative = np.clip(positions - (first + second) / 2, -bound, bound)
        out = wrapped.copy()
        out[..., 0::3], out[..., 1::3] = relative[..., 0], relative[..., 1]
        return out

    def collision_radii(self, params: Array) -> Array:
        """(R_e1e2, R_e1p, R_e2p), shape (..., 3)."""
        return self.radius_slope * params + self.radius_offset

    def drift(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        columns = []
        for car in range(3):
            heading = state[..., 3 * car + 2]
            columns += [self.speed * xp.cos(heading), self.speed * xp.sin(heading), zero]
        return xp.stack(columns, axis=-1)

    def _turn_matrix(self, state: Array, cars: tuple[int, ...]) -> Array:
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        one = zero + 1.0
        rows = []
        for i in range(self.state_dim):
            rows.append(xp.stack([one if i == 3 * car + 2 else zero for car in cars], axis=-1))
        return xp.stack(rows, axis=-2)

    def control_matrix(self, state: Array, params: Array) -> Array:
        return self._turn_matrix(state, (0, 1))

    def disturbance_matrix(self, state: Array, params: Array) -> Array:
        return self._turn_matrix(state, (2,))

    def pairwise_distances(self, state: Array) -> Array:
        """(‖e1 − e2‖, ‖e1 − p‖, ‖e2 − p‖), shape (..., 3)."""
        xp = array_namespace(state)

        def distance(i: int, j: int) -> Array:
            offset = xp.stack(
                [state[..., 3 * i] - state[..., 3 * j], state[..., 3 * i + 1] - state[..., 3 * j + 1]], -1
            )
            return euclidean_norm(offset)  # a zero (not NaN) derivative where two cars coincide

        return xp.stack([distance(0, 1), distance(0, 2), distance(1, 2)], axis=-1)

    def target(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        return xp.min(self.pairwise_distances(state) - self.collision_radii(params), axis=-1)
