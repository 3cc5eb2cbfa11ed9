"""The evaluation engine on the native vector env gives the episodes of the single-env engine.

For every scenario and filter mode, with the task policy and with random actions, the vector
engine (one ``gym.make_vec`` env per batch under ``SafetyFilterVectorWrapper``) and the single-env
engine (one env per episode) run the same seeds. The flags (failure, success, started_safe,
recoverable), step and override counts are equal; returns and minimum clearances agree within
``RELATIVE`` (1e-6) of their size, for two reasons:

- the vector envs compute with numpy's ``arctan2``/``hypot`` where the single envs call Python's
  ``math.atan2``/``math.hypot``, one ulp apart (``tests/test_native_vector_envs.py``);
- the float32 networks round their last bits differently with the batch size, and the vector
  engine's queries hold every row of the batch (the finished episodes' rows too) where the single
  engine's hold the running ones. Where the filter's action is continuous in ∇V (the rocket's
  thrust) those bits move the trajectory: by up to ~3e-7 m on clearances of ~20 m and 2e-9 on
  returns of ~16 in these episodes. Elsewhere the answers are the same bits.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import safe_envs
from filters import load_value_function
from filters.assurance.evaluate import evaluate
from filters.assurance.rollouts import MODES, choose_engine, random_policy, run_batch
from safe_envs.vector.rows import RowView, row_views
from safe_envs.vector.task_policies import batched_task_policy

torch.set_num_threads(1)

SCENARIOS = ("air3d", "rocket_landing", "three_vehicle", "human_robot")
#: short episodes of seeds chosen so that some end early (collisions, landings), some start inside
#: the tube and the filters act
CASES = {
    "air3d": ([4, 7, 10, 15], {"max_time": 0.5}),
    "rocket_landing": ([0, 1, 2, 3], {}),
    "three_vehicle": ([7, 9, 11, 13], {"max_time": 0.8}),
    "human_robot": ([0, 1, 2, 3], {"max_time": 1.5}),
}
RELATIVE = 1e-6
FLAGS = (
    "seed",
    "mode",
    "failure",
    "success",
    "started_safe",
    "recoverable",
    "out_of_bounds",
    "steps",
    "filtered_steps",
    "no_safe_steps",
)


@pytest.fixture(scope="module")
def models():
    return {name: load_value_function(name) for name in SCENARIOS}


def both_engines(name, vf, mode, policy_kind):
    spec, (seeds, overrides) = safe_envs.get_scenario(name), CASES[name]
    results = {}
    for engine in ("single", "vector"):
        policy = random_policy(0).for_chunk(seeds) if policy_kind == "random" else None
        results[engine] = run_batch(spec, vf, mode, seeds, None, policy, overrides, engine=engine)
    return results["single"], results["vector"]


def assert_same_episodes(single, vector):
    assert [r.seed for r in vector] == [r.seed for r in single]
    for a, b in zip(single, vector, strict=True):
        assert [getattr(b, key) for key in FLAGS] == [getattr(a, key) for key in FLAGS], (a, b)
        assert b.return_ == pytest.approx(a.return_, rel=RELATIVE, abs=1e-9)
        assert b.min_clearance == pytest.approx(a.min_clearance, rel=RELATIVE, abs=1e-9)


@pytest.mark.parametrize("policy_kind", ["task", "random"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_the_vector_engine_runs_the_single_engines_episodes(models, name, policy_kind):
    outcomes = {}
    for mode in MODES:
        single, vector = both_engines(name, models[name], mode, policy_kind)
        assert_same_episodes(single, vector)
        outcomes[mode] = vector
    # the comparison has something to compare: episodes that differ, and a filter that acts
    assert len({(r.steps, round(r.return_, 6)) for r in outcomes["none"]}) > 1
    assert sum(r.filtered_steps for mode in ("nominal", "adaptive") for r in outcomes[mode]) > 0
    assert all(r.filtered_steps == 0 for r in outcomes["none"])
    if name in ("air3d", "three_vehicle", "rocket_landing"):  # rows that end while others run on
        assert any(len({r.steps for r in outcomes[mode]}) > 1 for mode in MODES)
    if name in ("air3d", "three_vehicle"):
        assert {r.started_safe for r in outcomes["none"]} == {True, False}
    if name == "three_vehicle":  # β changes that put the state inside the new tube
        assert {r.recoverable for r in outcomes["none"]} == {True, False}


@pytest.mark.parametrize("version", ["v0", "v1"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_batched_task_policies_give_the_task_policys_actions(name, version):
    """The batched form reads the vector env's arrays; the task policy, row views with the cores'
    names. After random steps (across episode ends), they give the same actions, for all rows and
    for a subset, at each env version's defaults."""
    spec = safe_envs.get_scenario(name)
    defaults = spec.version_overrides(spec.version_id(version))
    overrides = {**defaults, **CASES[name][1], **({"pursuer": "random"} if spec.worst_case_opponent else {})}
    envs = spec.make_vector_env(6, None, **overrides)
    batched = batched_task_policy(spec.task_policy)
    assert batched is not None
    observations, _ = envs.reset(seed=10)
    rng = np.random.default_rng(0)
    space = envs.single_action_space
    for step in range(25):
        rows = np.arange(6) if step % 2 else np.array([4, 1, 2])
        expected = spec.task_policy(row_views(envs, rows), observations[rows])
        got = batched(envs, rows, observations[rows])
        np.testing.assert_array_equal(got, expected)
        assert got.dtype == expected.dtype == np.float32
        observations, *_ = envs.step(rng.uniform(space.low, space.high, (6, *space.shape)))
    envs.close()


def test_row_views_read_the_rows_with_the_single_envs_names_and_cannot_write():
    spec = safe_envs.get_scenario("human_robot")
    envs = spec.make_vector_env(3, None)
    envs.reset(seed=5)
    envs.step(np.array([[0.5], [-1.0], [2.0]]))
    singles = [spec.make_env().unwrapped for _ in range(3)]
    for i, single in enumerate(singles):
        single.reset(seed=5 + i)
        single.step(np.array([[0.5], [-1.0], [2.0]][i]))
    views = row_views(envs)
    for view, single in zip(views, singles, strict=True):
        assert isinstance(view, RowView) and view.unwrapped is view
        np.testing.assert_array_equal(view.robot, single.robot)
        assert view.belief == single.belief and isinstance(view.belief, float)
        assert view.steps == single.steps == 1
        np.testing.assert_array_equal(view.safety_state(), single.safety_state())  # a method, of row i
        np.testing.assert_array_equal(view.robot_goal, single.robot_goal)  # a constant of the env
        assert view.time == pytest.approx(single.time)
        with pytest.raises(ValueError):
            view.robot[0] = 1.0  # a read-only copy
        with pytest.raises(AttributeError):
            view.robot = np.zeros(3)
    kept = views[0].robot
    envs.step(np.zeros((3, 1)))
    assert not np.array_equal(views[0].robot, kept), "a view reads the row as it is now; a value kept stays"
    envs.close()


def test_a_users_policy_reading_core_attributes_runs_on_row_views(models):
    """A policy the engine knows nothing of is given views of the running rows, as the single engine
    gives it cores, and the episodes are the same."""
    spec = safe_envs.get_scenario("human_robot")
    seen = []

    def user_policy(cores, observations):
        seen.append(type(cores[0]).__name__)
        return spec.task_policy(cores, observations)

    results = {
        engine: run_batch(
            spec, models["human_robot"], "adaptive", [0, 1, 2], None, user_policy, {"max_time": 1.0}, engine=engine
        )
        for engine in ("single", "vector")
    }
    assert_same_episodes(results["single"], results["vector"])
    assert "RowView" in seen and "ParamHumanRobotEnv" in seen


def test_the_engine_choice():
    spec = safe_envs.get_scenario("air3d")
    assert choose_engine(spec) == "vector"
    assert choose_engine(spec, engine="single") == "single"

    def needs_cores(cores, observations):
        return spec.task_policy(cores, observations)

    needs_cores.needs_cores = True
    assert choose_engine(spec, needs_cores) == "single"
    with pytest.raises(ValueError, match="needs_cores"):
        choose_engine(spec, needs_cores, "vector")
    plugin = dataclasses.replace(spec, vector_entry_point=None)  # a user's scenario without a vector env
    assert choose_engine(plugin) == "single"
    with pytest.raises(ValueError, match="no native vector env"):
        choose_engine(plugin, engine="vector")
    with pytest.raises(ValueError, match="unknown engine"):
        choose_engine(spec, engine="sync")


def test_evaluate_gives_the_same_results_on_both_engines(models):
    """Through evaluate (chunks, random draws keyed by each chunk's seeds): the same episodes."""
    common = {"batch_size": 3, "progress": False, "policy": random_policy(0), "env_overrides": {"max_time": 0.3}}
    _, vector = evaluate("air3d", 6, models["air3d"], modes=("none", "adaptive"), **common)
    _, single = evaluate("air3d", 6, models["air3d"], modes=("none", "adaptive"), engine="single", **common)
    assert [(r.mode, r.seed) for r in vector] == [(r.mode, r.seed) for r in single]
    for a, b in zip(single, vector, strict=True):
        assert [getattr(b, key) for key in FLAGS] == [getattr(a, key) for key in FLAGS]
        assert b.return_ == pytest.approx(a.return_, rel=RELATIVE, abs=1e-9)
    with pytest.raises(ValueError, match="unknown engine"):
        evaluate("air3d", 2, models["air3d"], engine="fast", progress=False)


def test_the_batch_size_does_not_change_the_episodes(models):
    """The vector engine's default batch (500) and small batches give the same episodes: a row's
    episode depends on its seed, not on the rows stepped beside it."""
    common = {"progress": False, "env_overrides": {"max_time": 0.5}, "modes": ("none", "adaptive")}
    _, default = evaluate("air3d", 12, models["air3d"], **common)
    _, small = evaluate("air3d", 12, models["air3d"], batch_size=5, **common)
    assert [(r.mode, r.seed) for r in default] == [(r.mode, r.seed) for r in small]
    for a, b in zip(default, small, strict=True):
        assert [getattr(b, key) for key in FLAGS] == [getattr(a, key) for key in FLAGS]
        assert b.return_ == pytest.approx(a.return_, rel=RELATIVE, abs=1e-9)
    with pytest.raises(ValueError, match="batch_size"):
        evaluate("air3d", 2, models["air3d"], batch_size=0, progress=False)
