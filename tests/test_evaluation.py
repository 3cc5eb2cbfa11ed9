"""Rollout evaluation and the paper's Air3D demo with the shipped model."""

import math

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.evaluate import evaluate, summarize, wilson_interval
from filters.demos import run_air3d_engine_failure

torch.set_num_threads(1)


def test_wilson_interval_matches_known_values():
    low, high = wilson_interval(0, 500)
    assert low == 0.0 and high == pytest.approx(0.00762, abs=1e-4)  # the "rule of three"-like bound
    low, high = wilson_interval(50, 100)
    assert (low, high) == pytest.approx((0.4038, 0.5962), abs=1e-3)


def test_override_shares_count_steps_of_all_starts_and_of_safe_starts():
    from filters.assurance.statistics import EpisodeResult

    results = [
        EpisodeResult(seed=0, mode="adaptive", steps=100, filtered_steps=30, started_safe=True),
        EpisodeResult(seed=1, mode="adaptive", steps=50, filtered_steps=10, started_safe=True),
        EpisodeResult(seed=2, mode="adaptive", steps=50, filtered_steps=50, started_safe=False),
    ]
    summary = summarize(results)
    assert summary["override_fraction"] == pytest.approx(90 / 200)  # steps, not episodes, are counted
    assert summary["safe_start_override_fraction"] == pytest.approx(40 / 150)
    assert summarize(results[2:])["safe_start_override_fraction"] == 0.0  # no safe start: no steps


def test_every_mode_sees_the_same_episodes_and_filters_do_not_add_collisions(vf):
    summaries, results = evaluate("air3d", episodes=12, value_function=vf, batch_size=6, progress=False)
    by_mode = {mode: [r for r in results if r.mode == mode] for mode in ("none", "nominal", "adaptive")}
    seeds = [[r.seed for r in rs] for rs in by_mode.values()]
    assert seeds[0] == seeds[1] == seeds[2]
    starts = [[r.started_safe for r in rs] for rs in by_mode.values()]
    assert starts[0] == starts[1] == starts[2], "the same seed must give the same initial state"
    assert summaries["none"]["override_fraction"] == 0.0
    assert summaries["adaptive"]["override_fraction"] > 0.0
    assert summaries["adaptive"]["failure_rate"] <= summaries["none"]["failure_rate"]
    for summary in summaries.values():
        assert 0.0 <= summary["failure_ci_low"] <= summary["failure_rate"] <= summary["failure_ci_high"] <= 1.0
        assert math.isfinite(summary["mean_min_clearance"])


def test_engine_failure_demo_adaptive_escapes_and_nominal_is_caught(vf):
    adaptive = run_air3d_engine_failure(vf, "adaptive")
    nominal = run_air3d_engine_failure(vf, "nominal")
    assert not adaptive.collided and adaptive.min_distance > 0.25
    assert nominal.collided
    # both follow the same β schedule; only the adaptive filter sees the failure
    for rollout in (adaptive, nominal):
        assert rollout.series("beta").min() == pytest.approx(-1.5)
    assert np.mean(adaptive.filter_active[1:100]) > 0.5, "the adaptive filter must take over during the failure"


def test_env_overrides_change_the_episodes_and_leave_the_scenario_alone():
    from safe_envs import get_scenario

    rocket = load_value_function("rocket_landing")
    _, results = evaluate("rocket_landing", 3, rocket, progress=False, modes=("none",), env_overrides={"max_time": 0.3})
    assert all(r.steps == 30 and r.failure for r in results)  # the blind descent misses a 0.3 s episode
    assert "max_time" not in get_scenario("rocket_landing").eval_env_kwargs


def test_a_beta_drop_into_the_grown_tube_marks_the_episode_unrecoverable(vf):
    """Engine failure from a state that is safe at β = 1 but inside the tube at β = −1.5: no filter
    can save it, and the evaluation counts it apart."""
    from filters.assurance.rollouts import run_batch
    from filters.guard.convention import safety_convention
    from safe_envs import get_scenario
    from safe_envs.schedules import FunctionSchedule

    spec = get_scenario("air3d")
    rng = np.random.default_rng(4)
    states = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (20_000, 3))
    strong, weak = vf.value(states, [1.0]), vf.value(states, [-1.5])
    between = states[(strong > 0.05) & (weak < -0.02)][0]  # safe before the failure, inside after it
    system = vf.system
    drop = FunctionSchedule(
        system.beta_low, system.beta_high, system.nominal_beta, lambda t: [1.0 if t < 0.004 else -1.5]
    )
    keep = FunctionSchedule(system.beta_low, system.beta_high, system.nominal_beta, lambda t: [1.0])
    outcomes = {}
    for name, schedule in (("drop", drop), ("keep", keep)):
        start = {"relative": between, "evader": np.zeros(3)}
        overrides = {"beta_schedule": schedule, "max_time": 0.05}
        (result,) = run_batch(spec, vf, "adaptive", [0], None, env_overrides=overrides, reset_options=[start])
        outcomes[name] = result
    assert outcomes["drop"].started_safe and not outcomes["drop"].recoverable
    assert outcomes["keep"].recoverable
    assert safety_convention(vf, spec.make_env(vf).unwrapped).threshold < 0.05
    summary = summarize([outcomes["drop"], outcomes["keep"]])
    assert summary["recoverable_episodes"] == 1 and summary["unrecoverable_episodes"] == 1


def test_random_actions_are_keyed_by_each_batchs_seeds_not_by_the_batches_run_before(vf):
    """The episodes of seeds 3–5 are the same in a run of 6 episodes (their batch second) and in a
    run of those 3 alone: where and after what a batch runs does not change its draws."""
    from filters.assurance.rollouts import random_policy

    common = {"batch_size": 3, "modes": ("none",), "progress": False, "env_overrides": {"max_time": 0.3}}
    _, whole = evaluate("air3d", 6, vf, policy=random_policy(0), **common)
    _, alone = evaluate("air3d", 3, vf, seed=3, policy=random_policy(0), **common)
    assert [r.seed for r in alone] == [3, 4, 5]
    assert whole[3:] == alone
    course = lambda results: [(r.return_, r.min_clearance) for r in results]
    assert course(whole[:3]) != course(alone)  # other seeds, other episodes: the comparison tells them apart


def test_a_threshold_in_filter_kwargs_is_the_threshold_argument(vf):
    """``filter_kwargs={"threshold": …}`` sets the filter's threshold as ``threshold=`` does, and the
    two given apart must agree (the filter takes it once)."""
    common = {"modes": ("adaptive",), "progress": False, "env_overrides": {"max_time": 1.0}}
    _, through_kwargs = evaluate("air3d", 3, vf, filter_kwargs={"threshold": 0.5}, **common)
    _, as_argument = evaluate("air3d", 3, vf, threshold=0.5, **common)
    assert through_kwargs == as_argument
    _, default = evaluate("air3d", 3, vf, **common)
    assert [r.filtered_steps for r in default] != [r.filtered_steps for r in as_argument]  # 0.5 overrides more
    with pytest.raises(ValueError, match="disagree"):
        evaluate("air3d", 3, vf, threshold=0.1, filter_kwargs={"threshold": 0.5}, **common)


def test_leaving_the_workspace_and_steps_without_a_safe_option_are_counted():
    """Leaving the workspace is an outcome of its own (rate and interval), and the filter's steps
    without a safe option are counted in episodes and in steps."""
    from filters.assurance.statistics import EpisodeResult

    results = [
        EpisodeResult(seed=0, mode="adaptive", steps=100, out_of_bounds=True, no_safe_steps=3),
        EpisodeResult(seed=1, mode="adaptive", steps=50, failure=True, no_safe_steps=1),
        EpisodeResult(seed=2, mode="adaptive", steps=50, success=True),
        EpisodeResult(seed=3, mode="adaptive", steps=200, out_of_bounds=True),
    ]
    summary = summarize(results)
    assert summary["out_of_bounds_rate"] == 0.5
    assert (summary["out_of_bounds_ci_low"], summary["out_of_bounds_ci_high"]) == pytest.approx(wilson_interval(2, 4))
    assert summary["no_safe_action_episode_rate"] == 0.5
    assert summary["no_safe_action_step_fraction"] == pytest.approx(4 / 400)
    assert summary["failure_rate"] == 0.25 and summary["success_rate"] == 0.25


def test_no_collision_from_a_safe_start_comes_without_a_step_that_had_no_safe_option(vf):
    """Never silent: in Air3D's default episodes the nominal filter (β frozen, so it can be wrong)
    lets some safe starts collide, and each such episode had a step on which the filter said it
    had no safe option (``info["no_safe_action"]``)."""
    _, results = evaluate("air3d", 200, vf, seed=1000, modes=("nominal",), progress=False)
    collided = [r for r in results if r.failure and r.started_safe]
    assert collided, "the cases must hold collisions from safe starts"
    assert all(r.no_safe_steps > 0 for r in collided), [r.seed for r in collided if r.no_safe_steps == 0]
