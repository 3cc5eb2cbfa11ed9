"""The scenarios' task policies on a native vector env's arrays: one call for many sub-envs.

A scenario's task policy (``ScenarioSpec.task_policy``) takes a list of single-env cores and
stacks their attributes. Its batched form here takes the vector env and the sub-envs ``rows``
(M,) and reads the same attributes as rows of the vector env's arrays (``evader`` (N, 3),
``robot`` (N, 3), …), with the same operations in the same order, so that each sub-env gets the
action its single env's core would (``tests/test_vector_evaluation.py`` holds the two equal).

:func:`batched_task_policy` finds the batched form of a task policy; a user's scenario adds its
own with :func:`register_batched_task_policy`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from safe_envs.envs.air3d import air3d_task_policy, heading_controller
from safe_envs.envs.human_robot_steering import (
    human_robot_task_policy,
    robot_turns,
)
from safe_envs.envs.rocket_landing import descent_thrust, rocket_task_policy
from safe_envs.envs.three_vehicle import three_vehicle_task_policy
from safe_envs.systems.sets import wrap_angle

__all__ = ["BatchedTaskPolicy", "batched_task_policy", "register_batched_task_policy"]

#: (vector env, sub-env indices (M,), their observations (M, …)) → actions (M, a) in the env's units
BatchedTaskPolicy = Callable[[Any, np.ndarray, np.ndarray], np.ndarray]


def air3d_rows(env: Any, rows: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """:func:`~safe_envs.envs.air3d.air3d_task_policy`: head north, clipped to each evader's bound."""
    bounds = env.system.evader_turn_bound(env.beta[rows])
    return np.asarray(heading_controller(env.evader[rows, 2], bounds), dtype=np.float32).reshape(-1, 1)


def rocket_rows(env: Any, rows: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """:func:`~safe_envs.envs.rocket_landing.rocket_task_policy`: descend at 15 m/s, upright."""
    return descent_thrust(env.state[rows])


def three_vehicle_rows(env: Any, rows: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """:func:`~safe_envs.envs.three_vehicle.three_vehicle_task_policy`: each evader turns to its goal."""
    states, goals = env.state[rows], env.goals[rows]
    limit = env.system.max_turn_rate
    actions = []
    for car in range(2):  # the two evaders, each one array operation over the rows
        offset = goals[:, car] - states[:, 3 * car : 3 * car + 2]
        desired = np.arctan2(offset[:, 1], offset[:, 0])
        actions.append(np.clip(2.0 * wrap_angle(desired - states[:, 3 * car + 2]), -limit, limit))
    return np.stack(actions, axis=1).astype(np.float32)


def human_robot_rows(env: Any, rows: np.ndarray, observations: np.ndarray) -> np.ndarray:
    """:func:`~safe_envs.envs.human_robot_steering.human_robot_task_policy`: to the goal, straight
    or behind the human, as the env's ``robot_policy`` says."""
    robots, humans = env.robot[rows], env.human[rows]
    goals = np.broadcast_to(np.asarray(env.single_env.robot_goal, dtype=np.float64), (len(rows), 2))
    seeking = np.full(len(rows), env.single_env.robot_policy == "goal_seeking")
    return robot_turns(robots, humans, goals, env.human_heading[rows], seeking)


_BATCHED: dict[Callable[..., Any], BatchedTaskPolicy] = {
    air3d_task_policy: air3d_rows,
    rocket_task_policy: rocket_rows,
    three_vehicle_task_policy: three_vehicle_rows,
    human_robot_task_policy: human_robot_rows,
}


def register_batched_task_policy(policy: Callable[..., Any], batched: BatchedTaskPolicy) -> None:
    """Declare ``batched`` the vector-env form of the task policy ``policy`` (a user's scenario)."""
    if not callable(policy) or not callable(batched):
        raise TypeError("register_batched_task_policy takes the task policy and its batched form, both callable")
    _BATCHED[policy] = batched


def batched_task_policy(policy: Any) -> BatchedTaskPolicy | None:
    """The batched form of a scenario's task policy, or None where it has none."""
    try:
        return _BATCHED.get(policy)
    except TypeError:  # an unhashable policy object
        return None
