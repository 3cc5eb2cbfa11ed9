"""The vector form of :class:`safe_envs.envs.system_env.SystemEnv`: N rollouts of a system stepped as arrays.

``SystemVectorEnv(num_envs, system=system, dt=..., max_time=...)`` is the native vector env that
the engine builds for a system without a scenario env (a plugin system): resets are the single
env's (see :mod:`safe_envs.vector.base`); a step is the system's ``euler_step`` with the controls
saturated by its control set and the disturbance from the adversary's channel
(:mod:`safe_envs.vector.adversary`; zero until one is set).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.envs.system_env import SystemEnv, problem_events
from safe_envs.vector.base import ParamVectorEnv, StepRows

__all__ = ["SystemVectorEnv"]


class SystemVectorEnv(ParamVectorEnv):
    """N sub-envs of :class:`SystemEnv`; ``state`` (N, n) and ``beta`` (N, p) hold their states."""

    single_env_class = SystemEnv

    def __init__(self, num_envs: int = 1, *, system: Any, **env_kwargs: Any):
        # the state fields' shapes are the system's, so they are this env's own
        self.state_fields = {"state": (system.state_dim,), "beta": (system.beta_dim,)}
        super().__init__(num_envs, system=system, **env_kwargs)

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The states in the value function's coordinates (the system's canonical state), (M, n)."""
        return self.system.canonical_state(self.state[self._all_rows(rows)].copy())

    def opponent_moves(self, rows: np.ndarray) -> np.ndarray:
        """The adversary's disturbances (M, k) of the sub-envs ``rows``, zero where none is set."""
        if self.adversary_disturbances is not None:
            return self.adversary_disturbances[rows]
        return np.zeros((len(rows), self.system.disturbance_dim))

    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        system = self.system
        state, beta = self.state[rows], self.beta[rows]
        control = system.control_set.project(actions, state, beta)
        disturbance = None
        if system.has_disturbance:
            disturbance = system.disturbance_set.project(self.opponent_moves(rows), state, beta)
        state = system.euler_step(state, control, disturbance, beta, self.dt)
        steps = self.steps[rows] + 1
        beta = self.next_betas(rows, steps)
        events = problem_events(system, state, beta)
        terminated = events["failure"] | events["reached"]
        truncated = ~terminated & (steps >= self.max_steps)
        self.state[rows], self.beta[rows], self.steps[rows] = state, beta, steps
        info = {
            "beta": beta,
            "cost": np.where(events["failure"], 1.0, 0.0),
            "failure": events["failure"],
            "reached": events["reached"],
            "clearance": events["target"],
            "state": state.copy(),
            "time": steps * self.dt,
        }
        observations = np.concatenate([state, beta], axis=1).astype(np.float32)
        return observations, np.zeros(len(rows)), terminated, truncated, info
