"""Rocket landing on a drifting pad; β is the pad's horizontal centre."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from safe_envs.systems.base import Array, ControlAffineSystem, constant_bound
from safe_envs.systems.sets import Ball
from safe_envs.systems.xp import array_namespace


@dataclass(eq=False)
class RocketLanding(ControlAffineSystem):
    """Planar rocket as a rod. State (y, z, θ, ẏ, ż, θ̇); thrust (u1, u2) in a disk of radius 250.

    ÿ = u1 cos θ − u2 sin θ,  z̈ = u1 sin θ + u2 cos θ − g,  θ̈ = α u1.
    Reach the pad {|y − β| ≤ 20, z ≤ 20}: l = max(|y − β| − 20, z − 20), scaled by 1/150 outside
    the pad and 1/10 inside so that both sides are of order one.

    With ``ground_avoidance`` the problem is reach-avoid: reach the pad without touching the
    ground on the way, g = −z · ``ground_scale`` > 0 below it (an env crashes the rocket there);
    the state box then reaches below the ground (z ≥ −20 m) so that the training samples see
    the constraint.

    The scale of g sets how deep V can go: V = min_t max(l, max_{s ≤ t} g) is at best where a
    descent over the pad balances l = (z − 20) / 10 against g = −z · ground_scale. With the
    outside scale 1/150 that floor is −0.125 (at z = 18.75 m): the whole reachable set has
    |V| < 0.13, and a network error of 0.3 swamps it (a first candidate model had exactly this
    problem, and its certificate could not settle). With 1/10, the inside scale, it is −1 (at
    z = 10 m), as deep as the pure-reach value.
    """

    name = "rocket_landing"
    state_names = ("y", "z", "theta", "y_dot", "z_dot", "theta_dot")
    beta_names = ("pad_center",)
    control_names = ("thrust_lateral", "thrust_longitudinal")
    state_bounds = (
        (-150.0, 150.0),
        (10.0, 150.0),
        (-math.pi, math.pi),
        (-200.0, 200.0),
        (-200.0, 200.0),
        (-10.0, 10.0),
    )
    beta_bounds = ((-20.0, 20.0),)
    nominal_beta = (0.0,)
    periodic_dims = (2,)
    problem = "reach"
    #: models recorded before ``reach_horizon`` existed were trained at this value (the shipped one)
    legacy_constants: ClassVar[dict[str, Any]] = {"reach_horizon": 1.0}

    gravity: float = 9.81
    alpha: float = 0.3
    max_thrust: float = 250.0
    pad_half_width: float = 20.0
    pad_height: float = 20.0
    outside_scale: float = 1.0 / 150.0
    inside_scale: float = 1.0 / 10.0
    ground_avoidance: bool = True
    lowest_altitude: float = -20.0
    ground_scale: float = 1.0 / 10.0
    reach_horizon: float = 1.0
    """T (s), the horizon of the reach problem (the shipped model's 1 s). A shorter one trains the
    first stage of a time-marched model, e.g. ``train_filter.py rocket_landing --constant
    reach_horizon=0.5``, whose V(x, 0.5 s) a 1 s run then continues (``--terminal-model``)."""

    def __post_init__(self) -> None:
        self.horizon = float(self.reach_horizon)
        if self.ground_avoidance:  # the box reaches below the ground, where g > 0 must be learned
            bounds = list(type(self).state_bounds)
            bounds[1] = (self.lowest_altitude, bounds[1][1])
            self.state_bounds = tuple(bounds)
        self.control_set = Ball(radius=constant_bound(self.max_thrust), dim=2)

    def drift(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([state[..., 3], state[..., 4], state[..., 5], zero, zero - self.gravity, zero], axis=-1)

    def control_matrix(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        cos, sin = xp.cos(state[..., 2]), xp.sin(state[..., 2])
        zero = xp.zeros_like(cos)
        rows = [
            [zero, zero],
            [zero, zero],
            [zero, zero],
            [cos, -sin],
            [sin, cos],
            [zero + self.alpha, zero],
        ]
        return xp.stack([xp.stack(row, axis=-1) for row in rows], axis=-2)

    @property
    def has_constraint(self) -> bool:
        return bool(self.ground_avoidance)

    def constraint(self, state: Array, params: Array) -> Array:
        """g = −z · ground_scale: positive below the ground (scaled as l is inside the pad)."""
        return -state[..., 1] * self.ground_scale

    def target(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        raw = xp.maximum(xp.abs(state[..., 0] - params[..., 0]) - self.pad_half_width, state[..., 1] - self.pad_height)
        return xp.where(raw > 0, raw * self.outside_scale, raw * self.inside_scale)
