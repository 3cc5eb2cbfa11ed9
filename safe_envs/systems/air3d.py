"""Air3D: an evader avoids an adversarial pursuer; β shifts the evader's turn-rate bound."""

from __future__ import annotations

import math
from dataclasses import dataclass

from safe_envs.systems.base import Array, ControlAffineSystem, constant_bound
from safe_envs.systems.sets import Box
from safe_envs.systems.xp import array_namespace


@dataclass(eq=False)
class Air3D(ControlAffineSystem):
    """Relative Dubins game. State: pursuer position (x1, x2) in the evader's frame, relative heading x3.

    ẋ1 = −v_e + v_p cos x3 + ω_e x2,  ẋ2 = v_p sin x3 − ω_e x1,  ẋ3 = ω_p − ω_e,
    control ω_e ∈ [−(4 + β), 4 + β], disturbance ω_p ∈ [−3, 3], l = ‖(x1, x2)‖ − R.
    """

    name = "air3d"
    state_names = ("x1", "x2", "x3")
    beta_names = ("beta",)
    control_names = ("evader_turn_rate",)
    disturbance_names = ("pursuer_turn_rate",)
    state_bounds = ((-1.0, 1.0), (-1.0, 1.0), (-math.pi, math.pi))
    beta_bounds = ((-1.5, 1.5),)
    nominal_beta = (1.0,)
    periodic_dims = (2,)
    horizon = 1.0
    problem = "avoid"

    evader_speed: float = 0.75
    pursuer_speed: float = 0.75
    base_turn_rate: float = 4.0
    pursuer_turn_rate: float = 3.0
    collision_radius: float = 0.25

    def __post_init__(self) -> None:
        self.control_set = Box(
            low=self._lowest_turn_rate,
            high=self._highest_turn_rate,
            dim=1,
        )
        self.disturbance_set = Box(
            low=constant_bound(-self.pursuer_turn_rate), high=constant_bound(self.pursuer_turn_rate), dim=1
        )

    def _lowest_turn_rate(self, state: Array, params: Array) -> Array:
        return -self.evader_turn_bound(params)[..., None]

    def _highest_turn_rate(self, state: Array, params: Array) -> Array:
        return self.evader_turn_bound(params)[..., None]

    def evader_turn_bound(self, params: Array) -> Array:
        """ω̄_e(β) = base_turn_rate + β (4 + β)."""
        return self.base_turn_rate + params[..., 0]

    def drift(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        heading = state[..., 2]
        return xp.stack(
            [
                -self.evader_speed + self.pursuer_speed * xp.cos(heading),
                self.pursuer_speed * xp.sin(heading),
                xp.zeros_like(heading),
            ],
            axis=-1,
        )

    def control_matrix(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        column = xp.stack([state[..., 1], -state[..., 0], -xp.ones_like(state[..., 0])], axis=-1)
        return column[..., None]

    def disturbance_matrix(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([zero, zero, zero + 1.0], axis=-1)[..., None]

    def target(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        # + 1e-12 under the root: a zero (not NaN) derivative at the origin, l moved by ≤ 1e-6 there and
        # by < 1e-11 at the collision radius; 4× cheaper in numpy than euclidean_norm (filter step path)
        return xp.sqrt(state[..., 0] ** 2 + state[..., 1] ** 2 + 1e-12) - self.collision_radius
