"""What every parameter-conditioned environment offers the safety filter.

The filter needs, from ``env.unwrapped``: the system description, the true and nominal β, the
state in the value function's coordinates, and the action to apply when it overrides the
policy. Environments whose action *is* the system's control (Air3D, rocket, three vehicles)
keep the defaults below; the human–robot env, whose value function describes the human,
overrides them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.systems import ControlAffineSystem


class SafetyInterfaceMixin:
    """Default safety interface; an env sets ``self.system`` and keeps ``self.beta`` current."""

    system: ControlAffineSystem
    beta: np.ndarray
    nominal_beta: np.ndarray

    def safety_state(self) -> np.ndarray:
        """The state in the value function's coordinates, shape (n,)."""
        raise NotImplementedError

    def safety_value(self, value_function: Any, params: np.ndarray) -> float:
        """V at the current state for parameters ``params`` (> 0: safe for avoid problems)."""
        return float(value_function.value(self.safety_state()[None], params, clamp_params=True)[0])

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Map the system's control to the env's action (identity by default)."""
        return np.asarray(control, dtype=np.float32).reshape(self.action_space.shape)

    def safe_action(self, value_function: Any, params: np.ndarray) -> np.ndarray:
        """The value function's optimal control at the current state, as an action."""
        control = value_function.optimal_control(self.safety_state()[None], params, clamp_params=True)[0]
        return np.clip(self.control_to_action(control), self.action_space.low, self.action_space.high)
