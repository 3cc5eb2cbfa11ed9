"""The robot falsifier: the external walker, the CEM search over its headings, and the certificate."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import binom
from test_trajectory_filter import goal_seeker  # the goal-seeking robot written apart from the library

import safe_envs  # noqa: F401
from filters import load_value_function
from filters.assurance.robot_falsify import (
    RobotFalsification,
    RobotSearch,
    falsify_robot,
    goal_seeking_turns,
    robot_certificate_record,
)
from filters.assurance.search import SearchSettings
from filters.assurance.statistics import binomial_tail_epsilon
from safe_envs.systems.sets import wrap_angle


@pytest.fixture(scope="module")
def hri():
    return load_value_function("human_robot")


def test_the_external_walker_heads_within_the_arc_the_model_admits_at_the_current_belief():
    env = gym.make("ParamHumanRobot-v0", walker="external", obstacle_radius=0.35)
    core = env.unwrapped
    env.reset(seed=5, options={"belief": 0.6})
    rng = np.random.default_rng(0)
    edges = 0
    for step in range(40):
        s = [1.0, -1.0][step % 2] if step < 10 else float(rng.uniform(-1, 1))
        core.set_adversary_input(s)
        before, beta = core.human.copy(), core.beta.copy()
        goal_heading = float(core.system.goal_heading(before))
        width = float(core.system.heading_half_width(before, beta))
        env.step(np.zeros(1, np.float32))
        moved = core.human - before
        if np.any(np.abs(core.human) >= 2.0):  # clipped to the workspace: the step is no heading
            continue
        offset = float(wrap_angle(np.arctan2(moved[1], moved[0]) - goal_heading))
        assert abs(offset) <= width + 1e-9, (step, offset, width)
        np.testing.assert_allclose(offset, width * s, atol=1e-9)  # the obstacle is ignored: exactly w(b)·s
        edges += abs(abs(offset) - width) < 1e-9
    assert edges >= 10
    assert core.belief < 0.6, "headings off the goal direction lower the belief"
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        core.set_adversary_input(1.5)
    with pytest.raises(ValueError, match="external"):
        gym.make("ParamHumanRobot-v0").unwrapped.set_adversary_input(0.0)


def test_the_vector_env_walks_the_external_human_of_the_single_envs():
    kwargs = {"walker": "external", "max_time": 2.0}
    native = gym.make_vec("ParamHumanRobot-v0", num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make("ParamHumanRobot-v0", **kwargs) for _ in range(3)]
    native.reset(seed=11)
    for i, single in enumerate(singles):
        single.reset(seed=11 + i)
    rng = np.random.default_rng(1)
    for _ in range(30):  # within the 2 s episode, and too short for the pairs to meet
        inputs, actions = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, (3, 1)).astype(np.float32)
        native.set_adversary_inputs(inputs)
        native.step(actions)
        for i, single in enumerate(singles):
            single.unwrapped.set_adversary_input(inputs[i])
            single.step(actions[i])
            np.testing.assert_array_equal(native.human[i], single.unwrapped.human)
            np.testing.assert_array_equal(native.belief[i], single.unwrapped.belief)
    with pytest.raises(ValueError, match="one s per sub-env"):
        native.set_adversary_inputs(np.zeros(2))


def test_the_batched_goal_seeker_is_the_single_goal_seeker():
    env = gym.make("ParamHumanRobot-v0")
    env.reset(seed=2)
    core = env.unwrapped
    for _ in range(20):
        batched = goal_seeking_turns(core.robot[None], core.robot_goal)[0]
        np.testing.assert_array_equal(batched, goal_seeker(env))
        env.step(np.array([1.7], np.float32))


def test_the_falsifier_catches_the_unfiltered_robot(hri):
    result = falsify_robot(hri, 4, RobotSearch("none", samples=6, rounds=2))
    assert result.violations == 4, result.min_clearance
    assert np.all(result.worst_by_round[-1] <= result.worst_by_round[0])
    assert np.all(np.abs(result.worst_inputs) <= 1.0)


def test_the_same_seeds_give_the_same_answer_in_any_chunking(hri):
    search = RobotSearch("none", samples=5, rounds=2, seed=3)
    whole = falsify_robot(hri, 5, search, chunk_starts=5)
    pieces = falsify_robot(hri, 5, search, chunk_starts=2)
    tail = falsify_robot(hri, np.array([3, 4]), search, chunk_starts=1)
    np.testing.assert_array_equal(whole.min_clearance, pieces.min_clearance)
    np.testing.assert_array_equal(whole.worst_inputs, pieces.worst_inputs)
    np.testing.assert_array_equal(whole.min_clearance[3:], tail.min_clearance)
    # under the filter, whose check is one query for the chunk's rows
    filtered = RobotSearch("adaptive", samples=4, rounds=1, max_time=2.5, seed=3)
    one = falsify_robot(hri, 2, filtered, chunk_starts=2)
    two = falsify_robot(hri, 2, filtered, chunk_starts=1)
    np.testing.assert_allclose(one.min_clearance, two.min_clearance, rtol=0, atol=1e-9)
    assert one.violations == two.violations


def test_the_robot_search_runs_on_the_shared_search_settings_with_its_own_floors():
    search = RobotSearch("none", 6, 5, 2, seed=3)
    expected = SearchSettings(samples=5, rounds=2, segments=6, elite_fraction=0.25, min_elites=2, min_std=0.1, seed=3)
    assert search.settings == expected and search.elite_count == 2  # ⌈0.25 · 5⌉ = 2, and at least 2
    assert RobotSearch(samples=4).elite_count == 2 and RobotSearch(samples=12).elite_count == 3
    for name, value in [("segments", 0), ("samples", 2.5), ("rounds", 0), ("elite_fraction", 1.5), ("seed", -1)]:
        with pytest.raises(ValueError, match=name):
            RobotSearch(**{name: value})
    with pytest.raises(ValueError, match="at least 4"):
        RobotSearch(samples=3)
    with pytest.raises(ValueError, match="mode"):
        RobotSearch("off")


@pytest.mark.parametrize(("samples", "violations"), [(32, 0), (200, 3)])
def test_the_certificate_is_the_librarys_binomial_tail_bound(samples, violations):
    clearance = np.full(samples, 0.1)
    clearance[:violations] = -0.05
    result = RobotFalsification(
        indices=np.arange(samples),
        min_clearance=clearance,
        worst_inputs=np.zeros((samples, 8)),
        goal_reached=np.zeros(samples, dtype=bool),
        out_of_bounds=np.zeros(samples, dtype=bool),
        worst_by_round=clearance[None],
    )
    record = robot_certificate_record(RobotSearch(), result, 1e-3)
    assert (record["samples"], record["violations"]) == (samples, violations)
    assert record["epsilon"] == binomial_tail_epsilon(samples, violations, 1e-3)
    assert binom.cdf(violations, samples, record["epsilon"]) == pytest.approx(1e-3, rel=1e-6)
    assert record["adversary"].startswith("falsifier: CEM over the human's admitted headings")


def test_the_shipped_record_loads_and_states_its_bound(hri):
    record = hri.metadata["robot_closed_loop_certification"]
    assert record["epsilon"] == binomial_tail_epsilon(
        record["samples"], record["violations"], record["failure_probability"]
    )
    assert record["mode"] == "adaptive" and "trajectory filter (adaptive)" in record["policy"]
    assert record["violations"] <= record["epsilon"] * record["samples"]
