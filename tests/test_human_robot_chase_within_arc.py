"""The ``"sidestep"`` walker's chase within the admitted arc (``sidestep_within_arc``, ``-v1``'s).

The human heads for the robot as nearly as the arc the model admits at the current belief allows,
so each step's belief drop is one the filter's trajectory check anticipates
(:meth:`HumanFRT.lowest_belief_within`); the straight chase of ``-v0``'s walker drops it further.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from test_human_robot_sidestep_range import chases_in_lockstep
from test_native_vector_envs import make_pair

import safe_envs

V1_ID = safe_envs.get_scenario("human_robot").version_id("v1")


def _chase_steps(within_arc: bool, seed: int = 3, episodes: int = 8) -> np.ndarray:
    """Per chase step of random-turning robots against the v1 human: the heading's offset from the
    goal direction, the arc's half-width, the offset of the bearing to the robot, the belief
    before and after, and the lowest belief the model admits after one step from it."""
    env = gym.make(V1_ID, sidestep_within_arc=within_arc, sidestep_time=None, max_time=4.0).unwrapped
    rng = np.random.default_rng(seed)
    rows = []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        for _ in range(int(env.max_time / env.dt)):
            goal_heading = float(env.system.goal_heading(env.human))
            half_width = float(env.system.heading_half_width(env.human, env.beta))
            bearing = math.atan2(env.robot[1] - env.human[1], env.robot[0] - env.human[0])
            before, chased = env.belief, env.sidestep_steps
            lowest = float(env.system.lowest_belief_within(np.array([before]), 1)[0])
            *_, terminated, truncated, _ = env.step(rng.uniform(-2.0, 2.0, 1).astype(np.float32))
            if env.sidestep_steps == chased + 1.0:
                offset = math.remainder(env.human_heading - goal_heading, math.tau)
                to_robot = math.remainder(bearing - goal_heading, math.tau)
                rows.append((offset, half_width, to_robot, before, env.belief, lowest))
            if terminated or truncated:
                break
    return np.array(rows)


def test_the_v1_chase_keeps_to_the_admitted_arc_and_to_the_belief_drop_the_filter_plans_for():
    assert gym.spec(V1_ID).kwargs["sidestep_within_arc"] is True
    offset, half_width, bearing, before, after, lowest = _chase_steps(within_arc=True).T
    assert len(offset) > 50
    assert np.all(np.abs(offset) <= half_width + 1e-9)
    # the heading is the bearing to the robot where the arc holds it, the arc's nearer edge elsewhere
    np.testing.assert_allclose(offset, np.clip(bearing, -half_width, half_width), rtol=0, atol=1e-9)
    clipped = np.abs(bearing) > half_width
    assert 0 < np.count_nonzero(clipped) < len(offset)
    assert np.all(after >= lowest - 1e-12)
    assert np.min(after) < 0.05  # the human still leaves the prediction: the belief falls


def test_the_straight_chase_drops_the_belief_below_what_the_filter_plans_for():
    offset, half_width, _, before, after, lowest = _chase_steps(within_arc=False).T
    assert np.any(np.abs(offset) > half_width + 1e-3)
    assert np.any(after < lowest - 1e-3)


def test_the_vector_env_chases_within_the_arc_as_the_single_envs():
    sync, native = make_pair(V1_ID, {"max_time": 5.0}, 4, "NextStep")
    assert native.unwrapped.single_env.sidestep_within_arc
    assert chases_in_lockstep(sync, native, seed=11, steps=300) > 0
    sync.close()
    native.close()
