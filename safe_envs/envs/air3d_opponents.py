"""The simple players of Air3D's pursuer: pure pursuit and a random turn rate.

Both follow the :class:`safe_envs.opponents.Opponent` protocol; the env saturates what they ask
for to the pursuer's set (|ω_p| ≤ 3 rad/s). The worst-case pursuer is the value function's
(:class:`safe_envs.opponents.ValueFunctionOpponent`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_envs.systems import wrap_angle


class Air3DPurePursuit:
    """Turns the pursuer towards the evader: ω_p = 6 · bearing error (saturated by the env)."""

    gain = 6.0

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        x1, x2, x3 = env.relative
        error = wrap_angle(math.atan2(-x2, -x1) - x3)  # bearing of the evader seen from the pursuer
        return np.array([self.gain * float(error)])


class Air3DRandomPursuer:
    """ω_p uniform in the pursuer's set, drawn anew each step from the env's generator."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        low = env.system.disturbance_set.low(env.relative, env.beta)
        high = env.system.disturbance_set.high(env.relative, env.beta)
        return env.np_random.uniform(low, high)
