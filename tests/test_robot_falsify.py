"""The robot falsifier: the external walker, the CEM search over its headings, and the certificate."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import binom
from test_trajectory_filter import goal_seeker  # the goal-seeking robot written apart from the library

import safe_envs  # noqa: F401
from filters.assurance.robot_falsify import (
    NearStarts,
    RobotFalsification,
    RobotSearch,
    StartDistribution,
    certificate_key,
    falsify_robot,
    goal_seeking_turns,
    main,
    robot_certificate_record,
)
from filters.assurance.robot_strategies import pursuit_inputs
from filters.assurance.search import SearchSettings
from filters.assurance.statistics import binomial_tail_epsilon
from safe_envs.systems.sets import wrap_angle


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


def test_the_shipped_near_record_names_the_pursuit_and_the_near_starts(hri):
    record = hri.metadata["robot_closed_loop_certification_near"]
    assert (record["start_set"], record["strategy"], record["mode"]) == ("near", "pursuit", "adaptive")
    assert record["start_distribution"] == {
        "human": [-0.5, 0.0],
        "distance_low": 0.6,
        "distance_high": 1.5,
        "belief_low": 0.5,
        "belief_high": 0.99,
        "margin": 0.05,
    }
    assert "closed-loop pursuit" in record["adversary"] and record["starts"].startswith("near the human")
    assert record["opponent_steps"] is None, "the default filter, planning against the lowest belief within reach"
    assert record["samples"] + record["starts_called_unsafe"] == record["starts_drawn"]
    assert record["collisions_from_unsafe_starts"] <= record["starts_called_unsafe"]
    assert record["epsilon"] == binomial_tail_epsilon(
        record["samples"], record["violations"], record["failure_probability"]
    )
    assert record["samples"] >= record["starts_drawn"] // 4, "at least a quarter of the near starts called safe"


# ----- the closed-loop pursuit and the near starts (issue #45) ---------------------------------------


def test_the_pursuit_at_theta_zero_heads_within_the_arc_of_the_current_belief():
    count = 6
    envs = gym.make_vec(
        "ParamHumanRobot-v0", num_envs=count, vectorization_mode="vector_entry_point", walker="external"
    )
    envs.reset(seed=4)
    options = NearStarts().draw(np.arange(count), 0, None)
    for row in range(count):
        mask = np.arange(count) == row
        envs.reset(options={**{key: value[row] for key, value in options.items()}, "reset_mask": mask})
    system, speed = envs.single_env.system, envs.single_env.motion_model.speed
    inside = edges = 0
    start_belief, alive = envs.belief.copy(), np.ones(count, dtype=bool)
    for _ in range(30):
        s = pursuit_inputs(envs, np.zeros(count))
        assert np.all(np.abs(s) <= 1.0)
        # against θ = ±1 the input is pushed towards that edge
        assert np.all(pursuit_inputs(envs, np.ones(count)) >= s) and np.all(pursuit_inputs(envs, -np.ones(count)) <= s)
        before, beta = envs.human.copy(), envs.beta.copy()
        goal_heading = system.goal_heading(before)
        width = system.heading_half_width(before, beta)
        # written apart: the bearing to the robot 0.5 s ahead, clipped to the arc
        ahead = envs.robot[:, :2] + 0.5 * speed * np.stack([np.cos(envs.robot[:, 2]), np.sin(envs.robot[:, 2])], 1)
        bearing = np.arctan2(ahead[:, 1] - before[:, 1], ahead[:, 0] - before[:, 0])
        wanted = wrap_angle(bearing - goal_heading)
        envs.set_adversary_inputs(s)
        _, _, terminated, truncated, _ = envs.step(np.zeros((count, 1), np.float32))
        moved = envs.human - before
        free = alive & np.all(np.abs(envs.human) < 2.0, axis=1) & (np.linalg.norm(moved, axis=1) > 1e-9)
        alive &= ~(terminated | truncated)  # the next step resets the row (autoreset)
        offset = wrap_angle(np.arctan2(moved[:, 1], moved[:, 0]) - goal_heading)
        assert np.all(np.abs(offset[free]) <= width[free] + 1e-9)  # within the arc at the current belief
        np.testing.assert_allclose(offset[free], np.clip(wanted, -width, width)[free], atol=1e-9)
        inside += int(np.sum(free & (np.abs(s) < 1)))
        edges += int(np.sum(free & (np.abs(s) == 1)))
    assert inside and edges, (inside, edges)  # it pursues inside the arc and steps at its edge
    assert np.any(envs.belief < start_belief), "its edge steps lower the belief"


def test_the_near_starts_lie_in_the_workspace_at_the_stated_distances():
    starts = NearStarts()
    drawn = starts.draw(np.arange(400), 7, None)
    robot, human, belief = drawn["robot"], drawn["human"], drawn["belief"]
    distance = np.linalg.norm(robot[:, :2] - human, axis=1)
    assert np.all((distance >= 0.6) & (distance <= 1.5))
    assert np.all(np.abs(robot[:, :2]) <= 2.0 - starts.margin)
    assert np.all((belief >= 0.5) & (belief <= 0.99)) and np.all(np.abs(robot[:, 2]) <= np.pi)
    np.testing.assert_array_equal(human, np.tile([-0.5, 0.0], (400, 1)))
    bearing = np.arctan2(robot[:, 1] - human[:, 1], robot[:, 0] - human[:, 0])
    assert np.histogram(bearing, bins=8, range=(-np.pi, np.pi))[0].min() > 20  # any bearing
    assert np.histogram(robot[:, 2], bins=8, range=(-np.pi, np.pi))[0].min() > 20  # any heading
    again = starts.draw(np.array([399, 3]), 7, None)  # per start index, in any order
    np.testing.assert_array_equal(again["robot"], robot[[399, 3]])
    assert not np.array_equal(starts.draw(np.arange(3), 8, None)["robot"], robot[:3])
    # a human by the workspace's edge: the robot is drawn again until it starts inside
    edge = NearStarts(human=(-1.6, 0.0)).draw(np.arange(200), 0, None)["robot"]
    assert np.all(np.abs(edge[:, :2]) <= 1.95)
    assert "U[0.6, 1.5] m" in starts.describe() and "(-0.5, 0)" in starts.describe()
    for bad in ({"distance_low": 0.0}, {"distance_low": 2.0, "distance_high": 1.0}, {"belief_high": 1.5}):
        with pytest.raises(ValueError):
            NearStarts(**bad)


def test_the_pursuit_catches_the_unfiltered_robot_more_often_than_the_open_loop_search(hri):
    near = NearStarts()
    budget = {"samples": 4, "rounds": 1, "max_time": 4.0, "starts": near}
    open_loop = falsify_robot(hri, 8, RobotSearch("none", **budget))
    pursuit = falsify_robot(hri, 8, RobotSearch("none", strategy="pursuit", **budget))
    assert pursuit.violations >= 5 and pursuit.violations > open_loop.violations, (
        pursuit.min_clearance,
        open_loop.min_clearance,
    )
    assert np.all(pursuit.called_safe) and np.all(np.abs(pursuit.worst_inputs) <= 1.0)


def test_the_pursuit_catches_the_filter_that_ignores_the_belief_it_moves(hri):
    """Near start 3 (seed 0): the filter at opponent_steps=0 calls it safe and is caught; the
    default filter, planning against the lowest belief within reach, calls it unsafe."""
    budget = {"samples": 4, "rounds": 1, "max_time": 4.0, "starts": NearStarts(), "strategy": "pursuit"}
    frozen = falsify_robot(hri, np.array([3]), RobotSearch("adaptive", opponent_steps=0, **budget))
    assert frozen.violations == 1 and frozen.called_unsafe == 0, frozen.min_clearance
    default = falsify_robot(hri, np.array([3]), RobotSearch("adaptive", **budget))
    assert default.called_unsafe == 1 and default.violations == 0
    assert default.unsafe_start_collisions == int(default.collided.sum())


def test_the_default_filter_is_not_caught_from_the_near_starts_it_calls_safe(hri):
    """The same pursuit against the default filter (planning against the lowest belief within reach):
    no collision from a near start it calls safe, and it still calls most of them safe."""
    budget = {"samples": 4, "rounds": 1, "max_time": 4.0, "starts": NearStarts(), "strategy": "pursuit"}
    result = falsify_robot(hri, np.arange(6), RobotSearch("adaptive", **budget))
    assert result.violations == 0, result.min_clearance[result.called_safe]
    assert result.called_safe.sum() >= 3, result.called_safe


def test_violations_count_only_starts_the_filter_calls_safe():
    clearance = np.array([-0.1, -0.2, 0.3, 0.1])
    result = RobotFalsification(
        indices=np.arange(4),
        min_clearance=clearance,
        worst_inputs=np.zeros((4, 8)),
        goal_reached=np.zeros(4, dtype=bool),
        out_of_bounds=np.zeros(4, dtype=bool),
        worst_by_round=clearance[None],
        called_safe=np.array([True, False, True, False]),
    )
    assert (result.violations, result.called_unsafe, result.unsafe_start_collisions) == (1, 2, 1)
    search = RobotSearch(starts=NearStarts(), strategy="pursuit")
    record = robot_certificate_record(search, result, 1e-3)
    assert (record["samples"], record["violations"], record["starts_drawn"]) == (2, 1, 4)
    assert (record["starts_called_unsafe"], record["collisions_from_unsafe_starts"]) == (2, 1)
    assert record["epsilon"] == binomial_tail_epsilon(2, 1, 1e-3) and record["worst_clearance"] == -0.1
    assert record["start_set"] == "near" and record["starts"].startswith("near the human")
    assert record["start_distribution"]["distance_high"] == 1.5 and record["strategy"] == "pursuit"
    assert "closed-loop pursuit" in record["adversary"] and record["search"]["lead_s"] == 0.5
    assert certificate_key(search) == "robot_closed_loop_certification_near"
    assert certificate_key(RobotSearch()) == "robot_closed_loop_certification"
    assert RobotSearch().starts == StartDistribution() and RobotSearch().strategy == "open_loop"
    with pytest.raises(ValueError, match="strategy"):
        RobotSearch(strategy="chase")
    with pytest.raises(ValueError, match="opponent_steps"):
        RobotSearch("none", opponent_steps=0)


def test_the_command_line_takes_the_strategy_the_start_set_and_the_seed(capsys):
    main(
        ["--starts", "2", "--start-set", "near", "--strategy", "pursuit", "--mode", "none"]
        + ["--samples", "4", "--rounds", "1", "--seed", "5"]
    )
    out = capsys.readouterr().out
    assert "none, pursuit, near starts:" in out and "in 2 starts called safe" in out
    with pytest.raises(SystemExit):
        main(["--opponent-steps", "0", "--write"])
