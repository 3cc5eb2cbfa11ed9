"""The vector form of ParamAir3D-v0: N evader–pursuer games stepped as arrays.

Each step repeats :meth:`safe_envs.envs.air3d.ParamAir3DEnv._step` on (M, …) arrays; resets,
schedules and drawing are the single env's (see :mod:`safe_envs.vector.base`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.envs.air3d import ParamAir3DEnv
from safe_envs.envs.air3d_opponents import Air3DPurePursuit, Air3DRandomPursuer
from safe_envs.envs.air3d_schedules import recoverable_beta
from safe_envs.vector.base import ParamVectorEnv, StepRows
from safe_envs.vector.scalar_twins import uniform_draws, wrap_angle_as_float


def pure_pursuit(vector_env: Any, rows: np.ndarray) -> np.ndarray:
    """:class:`Air3DPurePursuit` for the sub-envs ``rows``: 6 · bearing error, (M, 1)."""
    x1, x2, x3 = vector_env.relative[rows].T
    error = wrap_angle_as_float(np.arctan2(-x2, -x1) - x3)
    return (Air3DPurePursuit.gain * error)[:, None]


def random_pursuer(vector_env: Any, rows: np.ndarray) -> np.ndarray:
    """:class:`Air3DRandomPursuer` for the sub-envs ``rows``: uniform in the pursuer's set, (M, 1)."""
    system, state, params = vector_env.system, vector_env.relative[rows], vector_env.beta[rows]
    low, high = system.disturbance_set.low(state, params), system.disturbance_set.high(state, params)
    return uniform_draws(vector_env.generators(rows), low, high)


class Air3DVectorEnv(ParamVectorEnv):
    """``gym.make_vec("ParamAir3D-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``.

    Arguments, spaces, rewards and info are those of :class:`ParamAir3DEnv` (its docstring), per
    sub-env; ``relative`` (N, 3), ``evader`` (N, 3) and ``beta`` (N, 1) hold the state. The
    adversary's channel (:mod:`safe_envs.vector.adversary`) sets the pursuer's turn rate and β
    (β from it is not held by ``recoverable_drops``).
    """

    single_env_class = ParamAir3DEnv
    system_state_field = "relative"
    state_fields = {"relative": (3,), "evader": (3,), "goal_seen": (), "beta": (1,)}
    bool_fields = frozenset({"goal_seen"})
    opponent_rules = {Air3DPurePursuit: pure_pursuit, Air3DRandomPursuer: random_pursuer}

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The relative states (x1, x2, x3), (M, 3)."""
        return self.relative[self._all_rows(rows)].copy()

    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        env, system, dt = self.single_env, self.system, self.dt
        state, params, evader = self.relative[rows], self.beta[rows], self.evader[rows]
        control = system.control_set.project(actions, state, params)
        disturbance = system.disturbance_set.project(self.opponent_moves(rows), state, params)

        xe, ye, theta = evader.T
        speed = system.evader_speed
        evader = np.stack(
            [
                xe + dt * speed * np.cos(theta),
                ye + dt * speed * np.sin(theta),
                wrap_angle_as_float(theta + dt * control[:, 0]),
            ],
            axis=1,
        )
        relative = system.euler_step(state, control, disturbance, params, dt)
        steps = self.steps[rows] + 1
        distance = np.hypot(relative[:, 0], relative[:, 1])
        beta = self.next_betas(rows, steps)
        if env.recoverable_drops and self.adversary_betas is None:
            beta = recoverable_beta(params, beta, distance)
        collision = distance <= system.collision_radius
        reached = evader[:, 1] >= env.goal_y
        goal_seen = self.goal_seen[rows]
        reward = env.progress_scale * (evader[:, 1] - ye)
        reward = np.where(reached & ~goal_seen, reward + env.goal_bonus, reward)
        reward = np.where(collision, reward - env.collision_penalty, reward)
        terminated = collision | (env.terminate_on_goal & reached)
        truncated = (steps >= self.max_steps) & ~terminated

        self.relative[rows], self.evader[rows], self.beta[rows] = relative, evader, beta
        self.goal_seen[rows] = goal_seen | reached
        self.steps[rows] = steps
        info = {
            "beta": beta,
            "cost": np.where(collision, 1.0, 0.0),
            "collision": collision,
            "goal_reached": reached,
            "distance": distance,
            "clearance": distance - system.collision_radius,
            "state": relative,
            "evader": evader,
            "pursuer": _pursuer_poses(evader, relative),
            "time": steps * dt,
            "control": control,
            "disturbance": disturbance,
        }
        return self._observe(relative, evader, beta), reward, terminated, truncated, info

    def _observe(self, relative: np.ndarray, evader: np.ndarray, beta: np.ndarray) -> np.ndarray:
        x3, theta = relative[:, 2], evader[:, 2]
        columns = [relative[:, 0], relative[:, 1], np.sin(x3), np.cos(x3), evader[:, 0], evader[:, 1]]
        columns += [np.sin(theta), np.cos(theta), beta[:, 0]]
        obs = np.stack(columns, axis=1).astype(np.float32)
        space = self.single_observation_space
        return np.clip(obs, space.low, space.high)


def _pursuer_poses(evader: np.ndarray, relative: np.ndarray) -> np.ndarray:
    xe, ye, theta = evader.T
    x1, x2, x3 = relative.T
    cos, sin = np.cos(theta), np.sin(theta)
    return np.stack([xe + cos * x1 - sin * x2, ye + sin * x1 + cos * x2, wrap_angle_as_float(theta + x3)], axis=1)
