"""The vector safety filter (``SafetyFilterVectorWrapper``) decides as N single filters do.

**Same decisions.** For each scenario and filter setting, the wrapper over the native vector env
(sub-env i seeded with ``seed + i``) and N ``SafetyFilterWrapper``s over N single envs seeded
alike take the same policy actions (uniform random, a NaN now and then) for 100 steps, across
episode ends. On every step the single filters' applied actions, override flags, V, margins and
β agree with the vector wrapper's rows; under NEXT_STEP autoreset a sub-env reset by the step
reports no override and masks out its value. The same holds over a ``SyncVectorEnv`` of the single
envs, and with action wrappers below the filter (a vector ``RescaleAction``, or one in each
sub-env).

The sub-envs are the same bits as the single envs where no ``math.atan2``/``math.hypot`` steers
their dynamics (random pursuers, the default walker: see ``tests/test_native_vector_envs.py``). V
and ∇V come from one batched query instead of N one-state ones, which another BLAS kernel may
round differently in float32: applied actions agree within 5e-6 of the action range (the
rocket's nominal gradient filter, whose thrust follows ∇V's direction, differed by up to 2.1e-6
of its range with the counterexample-trained model of 2026-12-24), V within 1e-5, override flags
exactly.
"""

from __future__ import annotations

import functools
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import safe_envs
from filters import SafetyFilterVectorWrapper, SafetyFilterWrapper, load_value_function
from safe_envs.envs.air3d import ParamAir3DEnv

NUM_ENVS = 3
STEPS = 100
SEED = 7

#: case → (scenario, env kwargs (short episodes), filter options, autoreset mode)
CASES = {
    "air3d/lookahead": ("air3d", {"pursuer": "random", "max_time": 0.1}, {}, "NextStep"),
    "air3d/gradient_blend": (
        "air3d",
        {"pursuer": "random", "max_time": 0.1},
        {"method": "gradient", "smoothing": "blend"},
        "SameStep",
    ),
    "air3d/cbf_nominal": (
        "air3d",
        {"pursuer": "random", "max_time": 0.1},
        {"smoothing": "cbf", "mode": "nominal"},
        "NextStep",
    ),
    "three_vehicle/lookahead": ("three_vehicle", {"pursuer": "random", "max_time": 0.6}, {}, "NextStep"),
    "rocket_landing/lookahead": ("rocket_landing", {}, {}, "NextStep"),
    "rocket_landing/gradient_nominal": ("rocket_landing", {}, {"method": "gradient", "mode": "nominal"}, "SameStep"),
    "human_robot/trajectory": ("human_robot", {"max_time": 2.0}, {}, "NextStep"),
    "human_robot/gradient_nominal": (
        "human_robot",
        {"max_time": 2.0},
        {"method": "gradient", "mode": "nominal"},
        "NextStep",
    ),
}


@functools.cache
def value_function(scenario: str):
    return load_value_function(scenario)


def env_id(scenario: str) -> str:
    return safe_envs.get_scenario(scenario).env_id


def policy_actions(space: gym.spaces.Box, seed: int = 0) -> np.ndarray:
    """(STEPS, N, a) uniform actions, with a NaN in one sub-env every 23 steps."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(space.low, space.high, (STEPS, NUM_ENVS, *space.shape)).astype(np.float32)
    actions[5::23, 1, 0] = np.nan
    return actions


def single_filter_rollout(scenario, env_kwargs, options, autoreset, actions, wrap_single=None):
    """Per step, each single filter's (kind, info): "reset" for a sub-env reset by that step under NEXT_STEP."""
    envs = []
    for _ in range(NUM_ENVS):
        env = gym.make(env_id(scenario), **env_kwargs)
        env = wrap_single(env) if wrap_single else env
        envs.append(SafetyFilterWrapper(env, value_function(scenario), **options))
    for i, env in enumerate(envs):
        env.reset(seed=SEED + i)
    ended = [False] * NUM_ENVS
    steps = []
    for step_actions in actions:
        infos = []
        for i, env in enumerate(envs):
            if ended[i] and autoreset == "NextStep":
                _, info = env.reset()
                infos.append(("reset", info))
                ended[i] = False
                continue
            observation, _, terminated, truncated, info = env.step(step_actions[i])
            ended[i] = terminated or truncated
            if ended[i] and autoreset == "SameStep":  # the vector env returns the new episode's observation
                observation, _ = env.reset()
                ended[i] = False
            infos.append(("step", {**info, "observation": observation}))
        steps.append(infos)
    return steps


def assert_same_decisions(vector_env, reference, actions, tolerance: float) -> int:
    """Step ``vector_env`` with ``actions``; compare with the single filters; return the overrides."""
    vector_env.reset(seed=SEED)
    overrides, resets = 0, 0
    for t, (step_actions, singles) in enumerate(zip(actions, reference, strict=True)):
        observations, _, _, _, info = vector_env.step(step_actions)
        assert info["_filter_active"].all() and info["_beta_used"].all()
        for i, (kind, single) in enumerate(singles):
            where = f"step {t}, sub-env {i}"
            np.testing.assert_array_equal(info["beta_used"][i], single["beta_used"], err_msg=where)
            if kind == "reset":  # NEXT_STEP: the action was ignored
                resets += 1
                assert not info["filter_active"][i], where
                assert not info["_value"][i] and not info["_applied_action"][i], where
                continue
            assert info["_value"][i] and info["_applied_action"][i], where
            assert info["filter_active"][i] == single["filter_active"], where
            assert info["invalid_action"][i] == single["invalid_action"], where
            np.testing.assert_allclose(info["value"][i], single["value"], rtol=0, atol=1e-5, err_msg=where)
            np.testing.assert_allclose(info["margin"][i], single["margin"], rtol=0, atol=1e-5, err_msg=where)
            for key in ("applied_action", "filtered_action"):
                np.testing.assert_allclose(info[key][i], single[key], rtol=0, atol=tolerance, err_msg=f"{key}, {where}")
            np.testing.assert_array_equal(info["policy_action"][i], single["policy_action"], err_msg=where)
            np.testing.assert_allclose(observations[i], single["observation"], rtol=0, atol=1e-6, err_msg=where)
            overrides += int(single["filter_active"])
    vector_env.close()
    return overrides, resets


def action_tolerance(space: gym.spaces.Box) -> float:
    """5e-6 of the action range: float32 rounding of a batched ∇V, not a new decision (module docstring)."""
    return 5e-6 * max(1.0, float(np.max(space.high - space.low)))


def make_native(scenario, env_kwargs, autoreset, num_envs=NUM_ENVS):
    return gym.make_vec(
        env_id(scenario),
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode(autoreset),
        **env_kwargs,
    )


def make_sync(scenario, env_kwargs, autoreset, wrappers=None):
    return gym.make_vec(
        env_id(scenario),
        num_envs=NUM_ENVS,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode(autoreset)},
        wrappers=wrappers,
        **env_kwargs,
    )


@pytest.mark.parametrize("case", list(CASES))
def test_the_vector_filter_decides_as_single_filters(case):
    scenario, env_kwargs, options, autoreset = CASES[case]
    envs = SafetyFilterVectorWrapper(make_native(scenario, env_kwargs, autoreset), value_function(scenario), **options)
    actions = policy_actions(envs.single_action_space)
    reference = single_filter_rollout(scenario, env_kwargs, options, autoreset, actions)
    overrides, resets = assert_same_decisions(envs, reference, actions, action_tolerance(envs.single_action_space))
    assert overrides > 0, "the rollout must exercise the override"
    if autoreset == "NextStep":
        assert resets > 0, "the rollout must cross an episode end"


@pytest.mark.parametrize("case", ["air3d/lookahead", "rocket_landing/lookahead", "human_robot/gradient_nominal"])
def test_over_a_sync_vector_env_of_single_envs(case):
    scenario, env_kwargs, options, autoreset = CASES[case]
    envs = SafetyFilterVectorWrapper(make_sync(scenario, env_kwargs, autoreset), value_function(scenario), **options)
    actions = policy_actions(envs.single_action_space, seed=1)
    reference = single_filter_rollout(scenario, env_kwargs, options, autoreset, actions)
    overrides, resets = assert_same_decisions(envs, reference, actions, action_tolerance(envs.single_action_space))
    assert overrides > 0 and resets > 0


def rescale(env):
    return gym.wrappers.RescaleAction(env, np.float32(-1.0), np.float32(1.0))


def test_action_wrappers_below_the_filter_are_followed():
    scenario, env_kwargs, options, autoreset = CASES["air3d/lookahead"]
    actions = policy_actions(gym.spaces.Box(-1.0, 1.0, (1,), np.float32), seed=2)
    reference = single_filter_rollout(scenario, env_kwargs, options, autoreset, actions, wrap_single=rescale)
    tolerance = 1e-6 * 11.0  # the core's action range, [-5.5, 5.5]
    native = gym.wrappers.vector.RescaleAction(
        make_native(scenario, env_kwargs, autoreset), np.float32(-1.0), np.float32(1.0)
    )
    envs = SafetyFilterVectorWrapper(native, value_function(scenario))
    assert envs.action_chain.names == ("RescaleAction",)
    assert assert_same_decisions(envs, reference, actions, tolerance)[0] > 0
    sync = make_sync(scenario, env_kwargs, autoreset, wrappers=[rescale])
    envs = SafetyFilterVectorWrapper(sync, value_function(scenario))
    assert envs.sub_env_chains is not None and envs.sub_env_chains[0].names == ("RescaleAction",)
    assert assert_same_decisions(envs, reference, actions, tolerance)[0] > 0


def test_info_arrays_have_the_vector_shapes():
    envs = make_native("air3d", {"pursuer": "random"}, "NextStep", num_envs=5)
    envs = SafetyFilterVectorWrapper(gym.wrappers.vector.RecordEpisodeStatistics(envs), value_function("air3d"))
    _, info = envs.reset(seed=0)
    assert info["filter_active"].shape == (5,) and not info["filter_active"].any()
    assert info["beta_used"].shape == (5, 1) and info["_beta_used"].all()
    _, _, _, _, info = envs.step(np.zeros((5, 1), dtype=np.float32))
    shapes = {
        "filter_active": ((5,), np.bool_),
        "value": ((5,), np.float64),
        "margin": ((5,), np.float64),
        "beta_used": ((5, 1), np.float64),
        "invalid_action": ((5,), np.bool_),
        "outside_domain": ((5,), np.bool_),
        "policy_action": ((5, 1), np.float32),
        "filtered_action": ((5, 1), np.float32),
        "applied_action": ((5, 1), np.float32),
    }
    for key, (shape, dtype) in shapes.items():
        assert info[key].shape == shape and info[key].dtype == dtype, key
        assert info[f"_{key}"].shape == (5,) and info[f"_{key}"].all(), key
    assert "cost" in info and "clearance" in info  # the env's own keys stay
    with pytest.raises(ValueError, match=r"policy actions must have shape \(5, 1\)"):
        envs.step(np.zeros((4, 1)))
    envs.close()


class _Air3DVariant(ParamAir3DEnv):
    """Another env class: one filter decides for one kind of sub-env."""


class _OtherVectorEnv(gym.vector.VectorEnv):
    """A vector env whose sub-envs the filter cannot read."""

    def __init__(self):
        self.num_envs = 2
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, 2)
        self.single_observation_space = self.observation_space = self.action_space


def test_bad_configurations_are_refused_with_named_errors():
    vf = value_function("air3d")
    native = make_native("air3d", {"pursuer": "random"}, "NextStep")
    with pytest.raises(TypeError, match="wraps a gymnasium.vector.VectorEnv, got OrderEnforcing"):
        SafetyFilterVectorWrapper(gym.make("ParamAir3D-v0"), vf)
    with pytest.raises(TypeError, match="native vector env .* or a SyncVectorEnv .* got _OtherVectorEnv"):
        SafetyFilterVectorWrapper(_OtherVectorEnv(), vf)
    transformed = gym.wrappers.vector.TransformAction(native, lambda a: 0.5 * a)
    with pytest.raises(ValueError, match="TransformAction sits between the safety filter and the vector env"):
        SafetyFilterVectorWrapper(transformed, vf)
    with pytest.raises(ValueError, match="DictInfoToList sits between .* dict of arrays"):
        SafetyFilterVectorWrapper(gym.wrappers.vector.DictInfoToList(native), vf)
    with pytest.raises(ValueError, match="SafetyFilterVectorWrapper sits between .* overrides step"):
        SafetyFilterVectorWrapper(SafetyFilterVectorWrapper(native, vf), vf)
    with pytest.raises(ValueError, match="value function is for 'air3d', the env simulates 'three_vehicle'"):
        SafetyFilterVectorWrapper(make_native("three_vehicle", {"pursuer": "random"}, "NextStep"), vf)
    repeat = lambda env: gym.wrappers.TransformAction(env, lambda a: a, env.action_space)  # noqa: E731
    sync = make_sync("air3d", {"pursuer": "random"}, "NextStep", wrappers=[repeat])
    with pytest.raises(ValueError, match="sub-env 0 of the SyncVectorEnv: TransformAction sits between"):
        SafetyFilterVectorWrapper(sync, vf)
    mixed = gym.vector.SyncVectorEnv([lambda: ParamAir3DEnv(pursuer="random"), lambda: _Air3DVariant(pursuer="random")])
    with pytest.raises(ValueError, match="sub-env 1 is a _Air3DVariant, sub-env 0 a ParamAir3DEnv"):
        SafetyFilterVectorWrapper(mixed, vf)


def test_one_decision_per_stage_for_every_sub_env():
    """The value function is asked once for V of all N, then once for the look-ahead's successors."""
    vf = value_function("rocket_landing")
    envs = SafetyFilterVectorWrapper(make_native("rocket_landing", {}, "NextStep", num_envs=64), vf)
    envs.reset(seed=0)
    query = envs.safety_filter._query
    calls = []
    original_value, original_gradient = query.value, query.value_and_gradient
    query.value = lambda states, *a, **k: calls.append(("value", len(states))) or original_value(states, *a, **k)
    query.value_and_gradient = lambda states, *a, **k: (
        calls.append(("gradient", len(states))) or original_gradient(states, *a, **k)
    )
    envs.step(np.zeros((64, 2), dtype=np.float32))
    assert calls[0] == ("value", 64)
    assert len(calls) <= 2 and all(kind == "gradient" for kind, _ in calls[1:])
    assert math.isfinite(envs.threshold)


def test_a_masked_reset_of_a_sync_vector_env_marks_only_the_reset_rows():
    """With autoreset DISABLED, ``reset(options={"reset_mask": m})`` resets only the rows of m, and
    the filter's info masks say so (a SyncVectorEnv consumes the option: the mask is read first)."""
    scenario, env_kwargs, options, _ = CASES["air3d/lookahead"]
    envs = SafetyFilterVectorWrapper(make_sync(scenario, env_kwargs, "Disabled"), value_function(scenario), **options)
    envs.reset(seed=SEED)
    mask = np.array([True, False, True])
    _, infos = envs.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(infos["_filter_active"], mask)
    np.testing.assert_array_equal(infos["_beta_used"], mask)
