"""The human moves the robot's belief: the filter plans against the lowest belief it can produce.

The human's admitted headings (the arc at the current belief) drive the belief itself: one step at
the arc's edge drops b = 0.9 to 0.008. The filter plans against the lowest belief the admitted
headings can produce within its look-ahead (``FilterConfig.opponent_steps``), and the evaluation
calls a start safe only where that plan finds a clear path.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

import safe_envs
from filters import FilterConfig, SafetyFilterVectorWrapper
from safe_envs.systems.human_robot import update_belief


def edge_update(system, belief: float) -> float:
    """One Bayesian update at the edge of the arc the belief predicts (the lowest one step gives)."""
    width = float(system.heading_half_width(np.zeros(2), np.array([0.0, 0.0, belief])))
    return update_belief(belief, width, 0.0, system.confidence_low, system.confidence_high)


def test_the_lowest_belief_is_the_iterated_edge_update_and_a_lower_bound():
    system = safe_envs.get_system("human_robot")
    beliefs = np.array([0.5, 0.9, 0.98, 0.99, 0.999])
    for steps in (1, 3, 20):
        expected = beliefs.copy()
        for _ in range(steps):
            expected = np.array([edge_update(system, b) for b in expected])
        lowest = system.lowest_belief_within(beliefs, steps)
        # the table's grid point at or below b: never above the exact iterate, and close to it
        assert np.all(lowest <= expected + 1e-12)
        np.testing.assert_allclose(lowest, expected, rtol=0, atol=5e-3)
    assert edge_update(system, 0.9) < 0.01  # one admitted step collapses the belief
    # any heading in the arc gives at least the edge's update
    width = float(system.heading_half_width(np.zeros(2), np.array([0.0, 0.0, 0.9])))
    inside = [
        update_belief(0.9, h, 0.0, system.confidence_low, system.confidence_high)
        for h in np.linspace(-width, width, 41)
    ]
    assert min(inside) >= system.lowest_belief_within(np.array([0.9]), 1)[0]
    params = np.array([[0.3, -0.2, 0.9], [1.0, 1.0, 0.999]])
    planned = system.beta_within_reach_of_opponent(params, 20)
    np.testing.assert_array_equal(planned[:, :2], params[:, :2])
    assert planned[0, 2] < 1e-3 and planned[1, 2] > 0.99  # 0.999 (the env's ceiling) holds for 1 s


def chaser_inputs(envs, system) -> np.ndarray:
    """s of the arc towards the robot's position 0.5 s ahead: an edge step while the robot is
    outside the arc, which collapses the belief, then pursuit inside the widened arc."""
    human, robot = envs.human, envs.robot
    ahead = robot[:, :2] + 0.3 * np.stack([np.cos(robot[:, 2]), np.sin(robot[:, 2])], axis=1)
    desired = np.arctan2(ahead[:, 1] - human[:, 1], ahead[:, 0] - human[:, 0])
    offset = (desired - system.goal_heading(human) + np.pi) % (2 * np.pi) - np.pi
    return np.clip(offset / np.asarray(system.heading_half_width(human, envs.beta)), -1.0, 1.0)


def chase(hri, opponent_steps):
    """27 starts 0.8 m from the human (9 bearings, 3 headings), b₀ = 0.9, the goal-seeking robot
    under the adaptive filter against the chaser; (called safe at the first step, collided)."""
    starts = []
    for bearing in np.linspace(0, 2 * np.pi, 9, endpoint=False):
        position = np.array([-0.5, 0.0]) + 0.8 * np.array([math.cos(bearing), math.sin(bearing)])
        facing = math.atan2(-position[1], -0.5 - position[0])
        starts += [np.array([*position, facing + turn]) for turn in (0.0, math.pi / 2, -math.pi / 2)]
    envs = gym.make_vec(
        "ParamHumanRobot-v0", num_envs=len(starts), vectorization_mode="vector_entry_point", walker="external"
    )
    wrapped = SafetyFilterVectorWrapper(envs, hri, FilterConfig(opponent_steps=opponent_steps))
    wrapped.reset(seed=0)
    for row, robot in enumerate(starts):
        mask = np.zeros(len(starts), dtype=bool)
        mask[row] = True
        wrapped.reset(options={"robot": robot, "human": np.array([-0.5, 0.0]), "belief": 0.9, "reset_mask": mask})
    base, system = envs.unwrapped, envs.unwrapped.single_env.system
    running = np.ones(len(starts), dtype=bool)
    collided, no_safe = np.zeros_like(running), np.zeros_like(running)
    called_safe = None
    while running.any():
        base.set_adversary_inputs(chaser_inputs(base, system))
        goal = np.asarray(base.single_env.robot_goal)
        desired = np.arctan2(goal[1] - base.robot[:, 1], goal[0] - base.robot[:, 0])
        turn = np.clip(3.0 * ((desired - base.robot[:, 2] + np.pi) % (2 * np.pi) - np.pi), -2.0, 2.0)
        _, _, terminated, truncated, info = wrapped.step(turn[:, None].astype(np.float32))
        if called_safe is None:
            called_safe = ~info["no_safe_action"]
        collided |= running & info["collision"]
        no_safe |= running & info["no_safe_action"]
        running &= ~(terminated | truncated)
    envs.close()
    return called_safe, collided, no_safe


def test_a_belief_collapsing_chaser_catches_no_start_the_filter_calls_safe(hri):
    """Planning at the current belief (opponent_steps=0) lets the chaser collapse the belief and
    catch starts the filter called safe; planning against the lowest reachable belief (the
    default) calls fewer starts safe and none of those is caught, and every collision follows an
    unsafe start or a step without a safe option."""
    safe_now, caught_now, _ = chase(hri, 0)
    assert (caught_now & safe_now).sum() >= 2, "the chaser must beat the filter that ignores the belief's moves"
    safe, caught, no_safe = chase(hri, None)
    assert 0 < safe.sum() <= safe_now.sum()
    assert not (caught & safe).any()
    assert not (caught & safe & ~no_safe).any()


def test_the_evaluation_calls_a_start_safe_where_the_plan_finds_a_clear_path(hri):
    """started_safe for the human–robot env is the filter's own verdict at the lowest reachable
    belief: a start next to the human is unsafe even where the point margin at b₀ says otherwise."""
    from filters.assurance.rollouts import run_batch

    spec = safe_envs.get_scenario("human_robot")
    near = {"robot": np.array([-0.5, -0.7, math.pi / 2]), "human": np.array([-0.5, 0.0]), "belief": 0.9}
    far = {"robot": np.array([0.0, -1.6, math.pi / 2]), "human": np.array([-1.6, 0.0]), "belief": 0.9}
    results = run_batch(spec, hri, "adaptive", [0, 1], None, None, {"max_time": 0.2}, reset_options=[near, far])
    assert [r.started_safe for r in results] == [False, True]
