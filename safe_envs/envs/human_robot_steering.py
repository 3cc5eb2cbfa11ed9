"""How the robot of the human–robot env is steered: its turn-rate bound, one steering rule (turn
towards a desired heading with gain 4, saturated at ±2 rad/s), and the task policies built on it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.systems.sets import wrap_angle

#: the robot's turn-rate bound (rad/s): its action space is [−2, 2]
MAX_TURN_RATE = 2.0
#: turn rate per radian of heading error
TURN_GAIN = 4.0
#: the task policy passes behind a human that is ahead and nearer than this (m) ...
PASS_BEHIND_RANGE = 2.0
#: ... aiming this far behind it, along its last observed heading (m)
PASS_BEHIND_OFFSET = 1.0
#: the env's ``robot_policy`` choices: the scenario's task policy steers the robot this way
ROBOT_POLICIES = ("pass_behind", "goal_seeking")


def steer_towards(desired: np.ndarray | float, heading: np.ndarray | float) -> np.ndarray:
    """The turn rate that steers ``heading`` towards ``desired``: gain 4 on the wrapped error, saturated."""
    return np.clip(TURN_GAIN * wrap_angle(desired - heading), -MAX_TURN_RATE, MAX_TURN_RATE)


def goal_seeking_action(source: np.ndarray | gym.Env) -> np.ndarray:
    """A task policy for demos: turn the robot towards its goal with gain 4, saturated at ±2 rad/s.

    ``source`` is an observation (shape (13,) or (N, 13)) or the environment itself.
    """
    if isinstance(source, gym.Env):
        env = source.unwrapped
        to_goal = np.asarray(env.robot_goal) - env.robot[:2]
        heading = env.robot[2]
    else:
        obs = np.asarray(source, dtype=np.float64)
        to_goal = obs[..., 4:6]
        heading = np.arctan2(obs[..., 3], obs[..., 2])
    desired = np.arctan2(to_goal[..., 1], to_goal[..., 0])
    return np.asarray(steer_towards(desired, heading), dtype=np.float32)[..., None]


def human_robot_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """The robot of each env core's ``robot_policy``, batched over env cores: ``"goal_seeking"``
    (v1) turns straight for the goal (gain 4, saturated) and knows nothing of the human;
    ``"pass_behind"`` (v0) drives to the goal passing *behind* the human: while the human is
    ahead (towards the goal) and within 2 m, it steers for a point 1 m behind it along its last
    observed heading, else for the goal.

    A robot that cannot stop and aims straight at its goal meets the human's tube head-on and
    circles until the human has passed, and seldom arrives within the episode; going round behind
    the walker arrives (the README has the figures).
    """
    robots = np.stack([core.robot for core in cores])
    humans = np.stack([core.human for core in cores])
    goals = np.stack([core.robot_goal for core in cores])
    walking = np.array([core.human_heading for core in cores])
    seeking = np.array([core.robot_policy == "goal_seeking" for core in cores])
    return robot_turns(robots, humans, goals, walking, seeking)


def robot_turns(
    robots: np.ndarray, humans: np.ndarray, goals: np.ndarray, walking: np.ndarray, seeking: np.ndarray
) -> np.ndarray:
    """:func:`human_robot_task_policy` on arrays: :func:`pass_behind_turns`, with the rows where
    ``seeking`` (N,) is set turning straight for their goal instead; (N, 1), float32."""
    turns = pass_behind_turns(robots, humans, goals, walking)
    if np.any(seeking):
        offset = goals[seeking] - robots[seeking, :2]
        desired = np.arctan2(offset[:, 1], offset[:, 0])
        turns[seeking, 0] = steer_towards(desired, robots[seeking, 2]).astype(np.float32)
    return turns


def pass_behind_turns(robots: np.ndarray, humans: np.ndarray, goals: np.ndarray, walking: np.ndarray) -> np.ndarray:
    """:func:`human_robot_task_policy` on arrays: robot poses (N, 3), human positions (N, 2), robot
    goals (N, 2) and the human's headings (N,); turn rates (N, 1), float32."""
    behind = humans - PASS_BEHIND_OFFSET * np.stack([np.cos(walking), np.sin(walking)], axis=1)
    to_goal, to_human = goals - robots[:, :2], humans - robots[:, :2]
    ahead = (np.sum(to_goal * to_human, axis=1) > 0) & (np.hypot(to_human[:, 0], to_human[:, 1]) < PASS_BEHIND_RANGE)
    offset = np.where(ahead[:, None], behind, goals) - robots[:, :2]
    desired = np.arctan2(offset[:, 1], offset[:, 0])
    return steer_towards(desired, robots[:, 2]).astype(np.float32)[:, None]
