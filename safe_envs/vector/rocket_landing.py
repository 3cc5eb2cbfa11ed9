"""The vector form of ParamRocketLanding-v0: N rockets and their drifting pads stepped as arrays.

Each step repeats :meth:`safe_envs.envs.rocket_landing.ParamRocketLandingEnv._step` on (M, …)
arrays; resets, schedules and drawing are the single env's (see :mod:`safe_envs.vector.base`).
"""

from __future__ import annotations

import numpy as np

from safe_envs.envs.rocket_landing import ParamRocketLandingEnv
from safe_envs.vector.base import ParamVectorEnv, StepRows


class RocketLandingVectorEnv(ParamVectorEnv):
    """``gym.make_vec("ParamRocketLanding-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``.

    Arguments, spaces, rewards and info are those of :class:`ParamRocketLandingEnv`, per sub-env;
    ``state`` (N, 6), ``beta`` (N, 1) and ``last_control`` (N, 2) hold the state. The adversary's
    channel (:mod:`safe_envs.vector.adversary`) moves the pad (β); the rocket has no disturbance.
    """

    single_env_class = ParamRocketLandingEnv
    state_fields = {"state": (6,), "beta": (1,), "last_control": (2,)}

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The states (y, z, θ, ẏ, ż, θ̇), (M, 6)."""
        return self.state[self._all_rows(rows)].copy()

    @property
    def safety_horizon(self) -> np.ndarray | float | None:
        """Each sub-env's time-to-go until the landing deadline, (N,), or the one an adversary holds."""
        countdown = np.minimum(np.maximum(self.single_env.landing_deadline - self.time, 0.0), self.system.horizon)
        return self.held_safety_horizon(countdown)

    def pad_distances(self, state: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Distance (m) from each (y, z) to its pad region, (M,), as ``ParamRocketLandingEnv.pad_distance``."""
        dy = np.maximum(np.abs(state[:, 0] - beta[:, 0]) - self.system.pad_half_width, 0.0)
        dz = np.maximum(state[:, 1] - self.system.pad_height, 0.0)
        return np.hypot(dy, dz)

    def _events(self, state: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        env = self.single_env
        landed = self.system.target(state, beta) <= 0
        y, z = state[:, 0], state[:, 1]
        outside = (np.abs(y) > env.box_half_width) | (z > env.box_height)
        return landed, ~landed & ((z <= 0) | outside)

    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        env, system = self.single_env, self.system
        state, beta = self.state[rows], self.beta[rows]
        control = system.control_set.project(actions, state, beta)
        before = self.pad_distances(state, beta)
        state = system.euler_step(state, control, None, beta, self.dt)
        steps = self.steps[rows] + 1
        beta = self.next_betas(rows, steps)

        landed, crash = self._events(state, beta)
        distance = self.pad_distances(state, beta)
        reward = -env.shaping_scale * (distance - before)
        reward = reward - env.thrust_cost * np.sum(control**2, axis=1) / system.max_thrust**2
        reward = np.where(landed, reward + env.landing_bonus, reward)
        terminated = landed | crash
        truncated = (steps >= self.max_steps) & ~terminated
        missed = crash | truncated
        reward = np.where(missed, reward - env.crash_penalty, reward)

        self.state[rows], self.beta[rows], self.last_control[rows], self.steps[rows] = state, beta, control, steps
        info = {
            "beta": beta,
            "cost": np.where(crash, 1.0, 0.0),
            "landed": landed,
            "crash": crash,
            "missed": missed,
            "distance": distance,
            "clearance": state[:, 1].copy(),
            "state": state,
            "time": steps * self.dt,
            "control": control,
        }
        return self._observe(state, beta), reward, terminated, truncated, info

    def _observe(self, state: np.ndarray, beta: np.ndarray) -> np.ndarray:
        y, z, theta, y_dot, z_dot, theta_dot = state.T
        pad = beta[:, 0]
        raw = np.stack([y - pad, z, np.sin(theta), np.cos(theta), y_dot, z_dot, theta_dot, pad], axis=1)
        obs = (raw / self.single_env.obs_scale).astype(np.float32)
        space = self.single_observation_space
        return np.clip(obs, space.low, space.high)
