"""How the human of the human–robot env walks.

The default walker heads for its goal and walks round a disc obstacle its observer does not know
(:func:`detour_heading`); the env draws each step's heading from a von Mises distribution around
that intended heading, with the concentration κ(t) of the episode's schedule (the "distracted"
one: :func:`distracted_concentration`). The ``"arc_pursuit"`` walker is the adversary the robot's
model still admits: it heads for the robot within the arc of headings the model predicts
(:func:`arc_pursuit_heading`). The ``"sidestep"`` walker is the paper's human who leaves the
confident prediction: it walks as the default one until the robot is within its range
(``sidestep_range``, ``SIDESTEP_RANGE`` by default; ``-v1``'s is :data:`V1_SIDESTEP_RANGE`), then
heads straight for it, whatever the arc; its off-goal headings lower the belief. With
``sidestep_within_arc`` (``-v1``'s) it heads for the robot as nearly as the arc the model admits
at the current belief allows (:func:`arc_pursuit_heading`): it still leaves the prediction, as fast
as the model admits, so each step's belief drop is one the filter's trajectory check plans for
(:meth:`HumanFRT.lowest_belief_within`). With a
``sidestep_time`` it heads for the robot for at most that many seconds in all (the time it spends
within range counts), then walks on to its goal as the default walker, and the belief recovers
(:func:`sidestep_chases`). The ``"external"`` walker is driven from outside (a falsifier): each
step it takes the heading goal_heading + w(b)·s, s ∈ [−1, 1] set by the caller
(:func:`external_heading`), so it ranges over exactly the arc the model admits at the current
belief.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_envs.core import check_flag
from safe_envs.systems.human_robot import HUMAN_SPEED, HumanFRT
from safe_envs.systems.sets import wrap_angle

#: the walkers the env knows: None (towards its goal, von Mises headings, round the obstacle),
#: "arc_pursuit" (towards the robot, within the FRT's predicted heading arc at the current belief) or
#: "sidestep" (the default walker until the robot comes within SIDESTEP_RANGE, then straight at it) or
#: "external" (goal heading + w(b)·s, with s ∈ [−1, 1] set by the caller before each step)
WALKERS = (None, "arc_pursuit", "sidestep", "external")
#: the distance (m) to the robot within which the "sidestep" walker leaves its way and heads for it
#: (the default of the env's ``sidestep_range``, ``-v0``'s)
SIDESTEP_RANGE = 1.0
#: the robot's collision radius (m): a collision is ‖robot − human‖ ≤ it (the env's ``COLLISION_RADIUS``)
COLLISION_RADIUS = 0.3
#: the robot's speed (m/s) (the env's ``ROBOT_SPEED``)
ROBOT_SPEED = 0.6
#: the env's default step (s) and look-ahead (s: the time-to-go at which its filter queries the FRT)
DEFAULT_DT = 0.05
DEFAULT_LOOKAHEAD = 1.0


def widest_tube_reach(time_to_go: float = DEFAULT_LOOKAHEAD, collision_radius: float = COLLISION_RADIUS) -> float:
    """How far (m) from the human's observed position a robot of ``collision_radius`` can touch the
    human's FRT at ``time_to_go``, at any belief: the initial disc grown at the human's top speed,
    r + r₀ + v_H · τ (:meth:`HumanFRT.tube_ball`; 0.3 + 0.1 + 0.6 · 1 = 1 m at the env's look-ahead,
    the widest tube its filter and the evaluation's verdicts query; 1.3 m at the model's horizon)."""
    if not 0.0 <= time_to_go <= HumanFRT.horizon:
        raise ValueError(f"time_to_go must lie in [0, {HumanFRT.horizon}] s, got {time_to_go}")
    _, radii = HumanFRT().tube_ball(np.zeros((1, 3)), np.array([time_to_go]))
    return float(collision_radius + radii[0, 0])


#: the ``"sidestep"`` walker's range (m) in ParamHumanRobot-v1, 1.06 m: the reach of the widest tube
#: the filter queries (:func:`widest_tube_reach` at the look-ahead, 1 m) plus the most the gap can
#: close in one step, (v_H + v_R) · dt = 0.06 m. A chase then starts while the robot is outside the
#: tube at every belief, even after the step in which it starts, so the belief drop it causes widens
#: the tube round a robot still outside it, which the adaptive filter can keep clear. ``-v0``'s 1 m
#: is that reach itself: a chase starts with the robot on the widest tube's edge, and a belief drop
#: from near 1 (where the filter plans against a narrow arc) puts it inside, where no filter can act.
#: (The reach at the model's horizon, 1.3 m, is no tube the filter queries, and a chase from 1.36 m
#: catches almost no nominal robot: docs/reports/2026-12-24-v1-defaults.md.)
V1_SIDESTEP_RANGE = widest_tube_reach() + (HUMAN_SPEED + ROBOT_SPEED) * DEFAULT_DT
#: the ``"sidestep"`` walker's time (s) heading for the robot in ParamHumanRobot-v1 (its human starts
#: at (−1, 0), in the robot's way): long enough that a robot whose filter trusts the prediction is
#: caught, short enough that one the adaptive filter keeps clear still reaches its goal
V1_SIDESTEP_TIME = 1.0
#: within this distance (m) of its goal the human stands still
HUMAN_ARRIVAL_RADIUS = 0.1


def detour_heading(
    position: np.ndarray,
    goal_heading: np.ndarray,
    obstacle_center: np.ndarray,
    obstacle_radius: float,
    clearance: float,
    trigger_range: float,
) -> np.ndarray:
    """The heading the human intends: straight at its goal unless the obstacle blocks the way.

    A tangent-following rule: when the human is within ``trigger_range`` of the obstacle
    inflated by ``clearance`` and the goal direction points into that inflated disc, the human
    heads along the tangent to it, on the side the goal direction already leans to (left on a
    tie), pushing outwards if it is inside. Works on positions of shape (..., 2).
    """
    position = np.asarray(position, dtype=np.float64)
    offset_vec = np.asarray(obstacle_center, dtype=np.float64) - position
    distance = np.hypot(offset_vec[..., 0], offset_vec[..., 1])
    bearing = np.arctan2(offset_vec[..., 1], offset_vec[..., 0])
    inflated = obstacle_radius + clearance
    tangent = np.arcsin(np.clip(inflated / np.maximum(distance, 1e-9), 0.0, 1.0))
    offset = wrap_angle(goal_heading - bearing)
    blocked = (obstacle_radius > 0) & (distance < inflated + trigger_range) & (np.abs(offset) < tangent)
    side = np.where(offset >= 0, 1.0, -1.0)
    push_out = 2.0 * np.maximum(inflated - distance, 0.0)
    return np.where(blocked, bearing + side * (tangent + push_out), goal_heading)


def distracted_concentration(t: float, nominal: float, erratic: float) -> np.ndarray:
    """The "distracted" schedule of κ: nominal, erratic for 1 s ≤ t < 2.5 s, then nominal again."""
    return np.array([erratic if 1.0 <= t < 2.5 else nominal])


def arc_pursuit_heading(human: np.ndarray, robot: np.ndarray, goal_heading: float, half_width: float) -> float:
    """The bearing from the human to the robot position ``robot``, clipped to the arc of
    ``half_width`` round ``goal_heading``: the walker that closes on the robot fastest without
    leaving the prediction."""
    offset = robot - human
    bearing = math.atan2(offset[1], offset[0])
    return goal_heading + float(np.clip(wrap_angle(bearing - goal_heading), -half_width, half_width))


def sidestep_step_limit(sidestep_time: float | None, dt: float) -> int | None:
    """The steps the ``"sidestep"`` walker may head for the robot, ⌈sidestep_time / dt⌉ (None: no
    limit); counted in steps, so that no sum of dt's rounding adds or drops a step."""
    if sidestep_time is None:
        return None
    return math.ceil(sidestep_time / dt - 1e-9)


def sidestep_chases(
    human: np.ndarray,
    robot: np.ndarray,
    chased: np.ndarray | float,
    limit: int | None,
    sidestep_range: float = SIDESTEP_RANGE,
) -> np.ndarray:
    """Whether the ``"sidestep"`` walker heads for the robot this step: the robot is within
    ``sidestep_range`` of the human and the steps it has already spent heading for it, ``chased``,
    are fewer than ``limit`` (None: no limit, the walker of ``-v0``). Works on positions of shape
    (..., 2) and step counts of shape (...)."""
    offset = np.asarray(robot, dtype=np.float64) - np.asarray(human, dtype=np.float64)
    close = np.hypot(offset[..., 0], offset[..., 1]) < sidestep_range
    if limit is None:
        return close
    return close & (np.asarray(chased, dtype=np.float64) < limit)


def check_sidestep_time(value: float | None) -> float | None:
    """The env's ``sidestep_time`` as a float (None: no limit), or a ValueError unless finite and ≥ 0."""
    if value is None:
        return None
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"sidestep_time must be None or a finite time of at least 0 s, got {value}")
    return value


def check_sidestep_range(value: float) -> float:
    """The env's ``sidestep_range`` as a float, or a ValueError unless finite and > 0."""
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"sidestep_range must be a finite distance above 0 m, got {value}")
    return value


def set_sidestep_options(env: Any, sidestep_time: float | None, sidestep_range: float, within_arc: bool) -> None:
    """Check the ``"sidestep"`` walker's arguments and set them on the env: ``sidestep_time``,
    its limit in steps ``sidestep_step_limit`` (at the env's ``dt``), ``sidestep_range`` and
    ``sidestep_within_arc``."""
    env.sidestep_time = check_sidestep_time(sidestep_time)
    env.sidestep_step_limit = sidestep_step_limit(env.sidestep_time, env.dt)
    env.sidestep_range = check_sidestep_range(sidestep_range)
    env.sidestep_within_arc = check_flag("sidestep_within_arc", within_arc)


def check_adversary_input(value: np.ndarray) -> np.ndarray:
    """The external walker's inputs s as float64, each finite and within [−1, 1], or a ValueError."""
    value = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(value)) or np.any(np.abs(value) > 1.0):
        raise ValueError(f"the external walker's input s must be finite and within [-1, 1], got {value}")
    return value


def external_heading(goal_heading: np.ndarray, half_width: np.ndarray, adversary_input: np.ndarray) -> np.ndarray:
    """The external walker's heading goal_heading + w(b)·s: s = ±1 are the edges of the arc the FRT
    predicts at the current belief, s = 0 the goal direction."""
    return goal_heading + half_width * adversary_input


def walker_heading(env: Any, goal_heading: float) -> float:
    """The heading the env's human walks this step (its walker's rule, see the module docstring),
    given its goal's heading: a von Mises draw from the env's generator round the intended heading
    (:func:`detour_heading`) with the env's κ, or the adversary walkers' heading. A sidestep chase
    counts its step on the env (``sidestep_steps``)."""
    intended = detour_heading(
        env.human,
        goal_heading,
        env.obstacle_center,
        env.obstacle_radius,
        env.detour_clearance,
        env.detour_trigger_range,
    )
    heading = float(env.np_random.vonmises(float(intended), env.concentration))
    if env.walker == "arc_pursuit":  # within the arc the FRT predicts at the robot's current belief
        half_width = float(env.system.heading_half_width(env.human, env.beta))
        heading = arc_pursuit_heading(env.human, env.robot[:2], goal_heading, half_width)
    elif env.walker == "external":  # the caller's s within the arc at the current belief
        half_width = float(env.system.heading_half_width(env.human, env.beta))
        heading = float(external_heading(goal_heading, half_width, env.adversary_input))
    elif env.walker == "sidestep" and sidestep_chases(
        env.human, env.robot[:2], env.sidestep_steps, env.sidestep_step_limit, env.sidestep_range
    ):
        if env.sidestep_within_arc:  # the bearing to the robot, clipped to the arc the model admits
            half_width = float(env.system.heading_half_width(env.human, env.beta))
            heading = arc_pursuit_heading(env.human, env.robot[:2], goal_heading, half_width)
        else:
            heading = math.atan2(env.robot[1] - env.human[1], env.robot[0] - env.human[0])
        env.sidestep_steps += 1.0
    return heading
