"""The vector form of ParamThreeVehicle-v0: N three-car games stepped as arrays.

Each step repeats :meth:`safe_envs.envs.three_vehicle.ParamThreeVehicleEnv._step` on (M, …)
arrays; resets, schedules and drawing are the single env's (see :mod:`safe_envs.vector.base`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safe_envs.envs.three_vehicle import PAIR_NAMES, ParamThreeVehicleEnv
from safe_envs.envs.three_vehicle_opponents import (
    PURSUIT_GAIN,
    ThreeVehiclePurePursuit,
    ThreeVehicleRandomPursuer,
    ThreeVehicleStraightPursuer,
    reflect_at_walls,
)
from safe_envs.vector.base import ParamVectorEnv, StepRows
from safe_envs.vector.scalar_twins import uniform_draws, wrap_angle_as_float


def pure_pursuit(vector_env: Any, rows: np.ndarray) -> np.ndarray:
    """:class:`ThreeVehiclePurePursuit` for the sub-envs ``rows``: turn towards the nearer evader, (M, 1)."""
    state = vector_env.state[rows]
    evaders = state[:, [0, 1, 3, 4]].reshape(-1, 2, 2)
    offsets = evaders - state[:, None, 6:8]
    nearer = offsets[np.arange(len(rows)), np.argmin(np.hypot(offsets[..., 0], offsets[..., 1]), axis=1)]
    error = wrap_angle_as_float(np.arctan2(nearer[:, 1], nearer[:, 0]) - state[:, 8])
    return (PURSUIT_GAIN * error)[:, None]


def random_pursuer(vector_env: Any, rows: np.ndarray) -> np.ndarray:
    """:class:`ThreeVehicleRandomPursuer` for the sub-envs ``rows``: a held turn rate, redrawn at random, (M, 1)."""
    generators = vector_env.generators(rows)
    switch = uniform_draws(generators, np.zeros(len(rows)), np.ones(len(rows))) < vector_env.dt / (
        ThreeVehicleRandomPursuer.mean_period
    )
    turn = vector_env.pursuer_turn[rows]
    if np.any(switch):
        limit = vector_env.system.max_turn_rate
        chosen = np.flatnonzero(switch)
        turn[chosen] = uniform_draws([generators[j] for j in chosen], np.full(len(chosen), -limit), limit)
    vector_env.pursuer_turn[rows] = turn
    return turn[:, None]


def straight(vector_env: Any, rows: np.ndarray) -> np.ndarray:
    """:class:`ThreeVehicleStraightPursuer`: no turn, (M, 1)."""
    return np.zeros((len(rows), 1))


class ThreeVehicleVectorEnv(ParamVectorEnv):
    """``gym.make_vec("ParamThreeVehicle-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``.

    Arguments, spaces, rewards and info are those of :class:`ParamThreeVehicleEnv`, per sub-env;
    ``state`` (N, 9), ``goals`` (N, 2, 2), ``arrived`` (N, 2), ``bounced`` (N, 3),
    ``pursuer_turn`` (N,) and ``beta`` (N, 3) hold the state. The adversary's channel
    (:mod:`safe_envs.vector.adversary`) sets the pursuer's turn rate and the radii β.
    """

    single_env_class = ParamThreeVehicleEnv
    state_fields = {
        "state": (9,),
        "goals": (2, 2),
        "arrived": (2,),
        "bounced": (3,),
        "pursuer_turn": (),
        "beta": (3,),
    }
    bool_fields = frozenset({"arrived", "bounced"})
    opponent_rules = {
        ThreeVehiclePurePursuit: pure_pursuit,
        ThreeVehicleRandomPursuer: random_pursuer,
        ThreeVehicleStraightPursuer: straight,
    }

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The 9D states in the value function's coordinates, (M, 9), as ``ParamThreeVehicleEnv.safety_state``."""
        state = self.state[self._all_rows(rows)]
        return self.system.wrap_state(state.copy()) if self.single_env.walls else self.system.canonical_state(state)

    def _goal_distances(self, state: np.ndarray, goals: np.ndarray) -> np.ndarray:
        offsets = goals - state[:, [0, 1, 3, 4]].reshape(-1, 2, 2)
        return np.hypot(offsets[..., 0], offsets[..., 1])

    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        env, system = self.single_env, self.system
        state, beta, goals = self.state[rows], self.beta[rows], self.goals[rows]
        control = system.control_set.project(actions, state, beta)
        disturbance = system.disturbance_set.project(self.opponent_moves(rows), state, beta)
        previous_distances = self._goal_distances(state, goals)
        state = system.euler_step(state, control, disturbance, beta, self.dt)
        bounced = self.bounced[rows]
        if env.walls:
            state, bounced = reflect_at_walls(state)
        steps = self.steps[rows] + 1
        beta = self.next_betas(rows, steps)

        was_arrived = self.arrived[rows]
        distances_to_goals = self._goal_distances(state, goals)
        progress = np.where(was_arrived, 0.0, previous_distances - distances_to_goals)
        arrived = was_arrived | (distances_to_goals <= env.goal_radius)
        distances = system.pairwise_distances(state)
        radii = system.collision_radii(beta)
        margins = distances - radii
        collision = system.target(state, beta) <= 0
        goal_reached = np.all(arrived, axis=1)
        reward = env.progress_weight * np.sum(progress, axis=1)
        reward = reward + env.arrival_bonus * np.sum(arrived & ~was_arrived, axis=1)
        reward = np.where(collision, reward - env.collision_penalty, reward)
        terminated = collision | goal_reached
        truncated = ~terminated & (steps >= self.max_steps)

        self.state[rows], self.beta[rows], self.steps[rows] = state, beta, steps
        self.arrived[rows], self.bounced[rows] = arrived, bounced
        self.pursuer_turn[rows] = disturbance[:, 0]
        pair = np.full(len(rows), None, dtype=object)
        pair[collision] = np.asarray(PAIR_NAMES, dtype=object)[np.argmin(margins[collision], axis=1)]
        clearance = np.min(margins, axis=1)
        info = {
            "beta": beta,
            "radii": radii,
            "cost": np.where(collision, 1.0, 0.0),
            "collision": collision,
            "collision_pair": pair,
            "goal_reached": goal_reached,
            "evader_goals_reached": arrived.copy(),
            "distances": distances,
            "distance": clearance,
            "clearance": clearance.copy(),
            "wall_bounce": np.any(bounced, axis=1),
            "pursuer_turn_rate": disturbance[:, 0].copy(),
            "state": self.safety_states(rows),
            "time": steps * self.dt,
        }
        return self._observe(state, goals, arrived, beta), reward, terminated, truncated, info

    def _observe(self, state: np.ndarray, goals: np.ndarray, arrived: np.ndarray, beta: np.ndarray) -> np.ndarray:
        poses = state.reshape(-1, 3, 3)
        cars = np.stack([poses[..., 0], poses[..., 1], np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=2)
        evaders = poses[:, :2, :2]
        count = len(state)
        parts = [cars.reshape(count, -1), (goals - evaders).reshape(count, -1), arrived.astype(np.float64), beta]
        return np.concatenate(parts, axis=1).astype(np.float32)
