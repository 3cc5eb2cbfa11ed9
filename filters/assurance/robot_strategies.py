"""The players' strategies in the robot falsifier: the goal-seeking robot, and how a CEM
candidate becomes each step's s of the human.

The robot (:func:`goal_seeking_turns`) turns towards its goal with gain 3, saturated at ±2 rad/s,
and knows nothing of the human: the falsifier tests the filter, not a clever policy.

A candidate is one value per segment of the episode, in [−1, 1]; each step the env's
``"external"`` walker takes s ∈ [−1, 1] and heads at goal_heading + w(b)·s, where w(b) is the
half-width of the arc of headings the model admits at the current belief b. The strategies:

- ``"open_loop"``: the candidate's value *is* s (piecewise-constant s, blind to the robot);
- ``"pursuit"``: the candidate's value θ biases a pursuit of the robot (:func:`pursuit_inputs`):
  s = clip(offset / w(b) + θ, −1, 1), the offset being that of the heading towards the robot's
  position ``lead`` seconds ahead (at its speed, along its heading) from the goal direction. θ = 0
  is pure pursuit inside the arc: where the robot lies outside the arc it is a step at the arc's
  edge on the robot's side, which lowers the belief (0.9 to 0.008 in one step) and widens the arc
  for the steps after it; |θ| = 1 pushes to an edge. It is closed loop: each step reads the
  robot, the human and the belief of the vector env's public arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DEFAULT_LEAD", "GOAL_GAIN", "GOAL_TURN_LIMIT", "STRATEGIES", "goal_seeking_turns", "pursuit_inputs"]

#: the goal-seeking robot's gain (rad/s per rad of heading error) and turn-rate bound (rad/s)
GOAL_GAIN, GOAL_TURN_LIMIT = 3.0, 2.0

#: the strategies the robot falsifier searches
STRATEGIES = ("open_loop", "pursuit")
#: the pursuit's lead (s): it heads for the robot's position this far ahead
DEFAULT_LEAD = 0.5
#: the smallest half-width the pursuit divides by (rad)
MIN_HALF_WIDTH = 1e-9


def goal_seeking_turns(robot: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The goal-seeking robot's turn rates (N, 1) for poses (N, 3): gain 3 on the wrapped heading
    error to ``goal``, saturated at ±2 rad/s. It knows nothing of the human."""
    offset = np.asarray(goal, dtype=np.float64) - robot[:, :2]
    error = (np.arctan2(offset[:, 1], offset[:, 0]) - robot[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.clip(GOAL_GAIN * error, -GOAL_TURN_LIMIT, GOAL_TURN_LIMIT).astype(np.float32)[:, None]


def pursuit_inputs(envs: Any, theta: np.ndarray, lead: float = DEFAULT_LEAD) -> np.ndarray:
    """s (N,) of the pursuit biased by ``theta`` (N,) for every sub-env of the native vector env
    ``envs`` (its ``robot`` (N, 3), ``human`` (N, 2) and ``beta`` (N, 3) arrays, its system's
    ``goal_heading`` and ``heading_half_width``): s = clip(wrap(bearing to the robot ``lead`` s
    ahead − goal heading) / w(b) + θ, −1, 1)."""
    robot, human = np.asarray(envs.robot, dtype=np.float64), np.asarray(envs.human, dtype=np.float64)
    system = envs.single_env.system
    reach = lead * float(envs.single_env.motion_model.speed)
    ahead = robot[:, :2] + reach * np.stack([np.cos(robot[:, 2]), np.sin(robot[:, 2])], axis=1)
    bearing = np.arctan2(ahead[:, 1] - human[:, 1], ahead[:, 0] - human[:, 0])
    goal_heading = np.asarray(system.goal_heading(human), dtype=np.float64)
    half_width = np.asarray(system.heading_half_width(human, np.asarray(envs.beta)), dtype=np.float64)
    offset = (bearing - goal_heading + np.pi) % (2 * np.pi) - np.pi
    return np.clip(offset / np.maximum(half_width, MIN_HALF_WIDTH) + np.asarray(theta, dtype=np.float64), -1.0, 1.0)
