"""The three-vehicle env's walls and its simple pursuers: pure pursuit of the nearer evader, a
random turn rate held for random periods, and a pursuer that never turns.

The pursuers follow the :class:`safe_envs.opponents.Opponent` protocol; the env saturates what
they ask for to the pursuer's turn-rate set. The worst-case pursuer is the value function's
(:class:`safe_envs.opponents.ValueFunctionOpponent`). :mod:`safe_envs.vector.three_vehicle`
batches the same rules.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_envs.systems.sets import wrap_angle

__all__ = [
    "ARENA",
    "PURSUIT_GAIN",
    "ThreeVehiclePurePursuit",
    "ThreeVehicleRandomPursuer",
    "ThreeVehicleStraightPursuer",
    "reflect_at_walls",
]

#: the arena's half-width (m): the walls of ``walls=True`` and the start box
ARENA = 1.0
#: pure pursuit's turn-rate gain per radian of bearing error
PURSUIT_GAIN = 4.0


def reflect_at_walls(state: np.ndarray, bound: float = ARENA) -> tuple[np.ndarray, np.ndarray]:
    """Mirror every car that crossed a wall of [−bound, bound]² back inside (billiard reflection).

    ``state`` has shape (..., 9); returns the reflected state and, per car, whether it bounced.
    """
    poses = np.array(state, dtype=np.float64).reshape(state.shape[:-1] + (3, 3))
    x, y, heading = poses[..., 0], poses[..., 1], poses[..., 2]
    out_x, out_y = np.abs(x) > bound, np.abs(y) > bound
    x = np.where(out_x, np.sign(x) * 2 * bound - x, x)
    heading = np.where(out_x, math.pi - heading, heading)
    y = np.where(out_y, np.sign(y) * 2 * bound - y, y)
    heading = np.where(out_y, -heading, heading)
    poses = np.stack([x, y, wrap_angle(heading)], axis=-1)
    return poses.reshape(state.shape), out_x | out_y


class ThreeVehiclePurePursuit:
    """The pursuer turns towards the nearer evader (gain 4, saturated by the env)."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        state = env.state
        evaders = state[[0, 1, 3, 4]].reshape(2, 2)
        offsets = evaders - state[6:8]
        nearer = offsets[np.argmin(np.hypot(offsets[:, 0], offsets[:, 1]))]
        error = wrap_angle(math.atan2(nearer[1], nearer[0]) - state[8])
        return np.array([PURSUIT_GAIN * error])


class ThreeVehicleRandomPursuer:
    """Holds a uniform random turn rate for random periods (mean 0.5 s), from the env's generator."""

    mean_period = 0.5

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        if env.np_random.uniform() < env.dt / self.mean_period:
            limit = env.system.max_turn_rate
            env.pursuer_turn = float(env.np_random.uniform(-limit, limit))
        return np.array([env.pursuer_turn])


class ThreeVehicleStraightPursuer:
    """Never turns (for tests and demos)."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        return np.zeros(1)
