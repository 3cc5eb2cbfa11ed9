"""What every parameter-conditioned environment offers the safety filter.

The filter needs, from ``env.unwrapped``: the system description, the true and nominal β, the
state in the value function's coordinates, and the action to apply when it overrides the
policy. Environments whose action *is* the system's control (Air3D, rocket, three vehicles)
keep the defaults below; the human–robot env, whose value function describes the human rather
than the robot, overrides the hooks.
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
    #: time-to-go at which the filter queries V (None: the model's horizon)
    safety_horizon: float | None = None
    #: subtracted from V before comparing with the threshold (e.g. a collision radius)
    safety_offset: float = 0.0
    #: whether the env's action is the system's control, so that a CBF constraint applies to it
    action_is_control: bool = True
    #: whether the filter keeps out of the tube {V ≤ 0} (None: yes for avoid problems, no for reach)
    tube_is_unsafe: bool | None = None
    #: added to the filter's default threshold where the tube ignores the agent's own dynamics
    reaction_margin: float = 0.0

    def safety_state(self) -> np.ndarray:
        """The state in the value function's coordinates, shape (n,)."""
        raise NotImplementedError

    def nominal_params(self) -> np.ndarray:
        """The parameters a *nominal* filter assumes (the nominal β by default)."""
        return np.array(self.nominal_beta, dtype=np.float64)

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Map the system's control to the env's action (identity by default)."""
        return np.asarray(control, dtype=np.float32).reshape(self.action_space.shape)

    def action_from_gradient(self, gradient: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The safe action implied by ∇V at the current state: the optimal control by default."""
        state = self.safety_state()
        control = self.system.optimal_control(state, gradient, np.asarray(params, dtype=np.float64))
        return np.clip(self.control_to_action(control), self.action_space.low, self.action_space.high)

    def query_safety(self, value_function: Any, params: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(V − offset, ∇V, safe action) at the current state, from one network pass."""
        params = np.asarray(params, dtype=np.float64).reshape(1, -1)
        value, gradient = value_function.value_and_gradient(
            self.safety_state()[None], params, horizon=self.safety_horizon, clamp_params=True
        )
        return float(value[0]) - self.safety_offset, gradient[0], self.action_from_gradient(gradient[0], params[0])

    def safety_value(self, value_function: Any, params: np.ndarray) -> float:
        """V − offset at the current state for parameters ``params`` (> 0: safe for avoid problems)."""
        return self.query_safety(value_function, params)[0]

    def safe_action(self, value_function: Any, params: np.ndarray) -> np.ndarray:
        """The action the filter applies when it overrides the policy."""
        return self.query_safety(value_function, params)[2]
