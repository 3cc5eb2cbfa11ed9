"""The native vector envs (``safe_envs.vector``): the same episodes as N single envs, and the API.

**Same episodes.** For each scenario, opponent and schedule kind, the vector env and a
``SyncVectorEnv`` of N single envs (sub-env i seeded with ``seed + i``) take the same random
actions for a few hundred steps, across episode ends (autoreset NEXT_STEP and SAME_STEP), and
return the same observations, rewards, flags and info (keys, masks, dtypes, values). They agree bit
for bit, except for values the single env computes with Python's ``math.hypot``/``math.atan2``
on floats, where numpy's versions can round differently by one ulp (on CPUs where numpy runs
them through SIMD kernels, AVX-512 among them): those keys (and, where atan2 steers the opponent
or walker, the whole state) agree within 1e-9, their float32 observations within 1e-6 (one float32
rounding of values of order 1). 1e-9 is enough and tight: the largest difference these 250-step runs show on an
AVX-512 CPU is 7e-15 (the three-vehicle pursuer's turn rate, gain 4 times a one-ulp heading
error, carried a few steps), while a real divergence (another action, another draw) moves the
state by at least one step's effect of an action, 1e-3 or more.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import safe_envs
from filters import load_value_function
from safe_envs.envs.air3d import ParamAir3DEnv
from safe_envs.schedules import BetaSchedule
from safe_envs.vector import ParamVectorEnv
from safe_envs.vector.schedules import ScheduleBatch

ENV_IDS = {name: safe_envs.get_scenario(name).env_id for name in safe_envs.scenario_names()}
TOLERANCE = 1e-9
#: keys the single env computes with math.hypot (one ulp from numpy's)
HYPOT_KEYS = {"air3d": {"distance", "clearance"}, "rocket_landing": {"distance", "reward"}}
ALL = {"*"}  # math.atan2 steers the dynamics: the whole state agrees within the tolerance

CASES = {
    "air3d/worst_case": ("air3d", {"value_function": "air3d", "max_time": 0.3}, HYPOT_KEYS["air3d"], "NextStep"),
    "air3d/random": ("air3d", {"pursuer": "random", "max_time": 0.3}, HYPOT_KEYS["air3d"], "SameStep"),
    "air3d/pure_pursuit": ("air3d", {"pursuer": "pure_pursuit", "max_time": 0.3}, ALL, "NextStep"),
    "air3d/engine_failure": (
        "air3d",
        {"pursuer": "random", "beta_schedule": "engine_failure", "dt": 0.01},
        HYPOT_KEYS["air3d"],
        "SameStep",
    ),
    "rocket_landing/random": ("rocket_landing", {}, HYPOT_KEYS["rocket_landing"], "NextStep"),
    "rocket_landing/drift": ("rocket_landing", {"beta_schedule": "drift"}, HYPOT_KEYS["rocket_landing"], "SameStep"),
    "three_vehicle/worst_case": (
        "three_vehicle",
        {"value_function": "three_vehicle", "max_time": 1.5},
        set(),
        "NextStep",
    ),
    "three_vehicle/random": ("three_vehicle", {"pursuer": "random", "max_time": 1.5}, set(), "SameStep"),
    "three_vehicle/radii_jump": (
        "three_vehicle",
        {"pursuer": "pure_pursuit", "beta_schedule": "radii_jump", "max_time": 1.5},
        ALL,
        "NextStep",
    ),
    "three_vehicle/walls": (
        "three_vehicle",
        {"pursuer": "straight", "walls": True, "max_time": 2.0},
        set(),
        "NextStep",
    ),
    "three_vehicle/pure_pursuit": ("three_vehicle", {"pursuer": "pure_pursuit", "max_time": 1.5}, ALL, "NextStep"),
    "human_robot/default": ("human_robot", {"max_time": 3.0}, set(), "NextStep"),
    "human_robot/random_kappa": ("human_robot", {"beta_schedule": "random", "max_time": 3.0}, set(), "SameStep"),
    "human_robot/arc_pursuit": (
        "human_robot",
        {"walker": "arc_pursuit", "beta_schedule": "distracted", "max_time": 3.0},
        ALL,
        "NextStep",
    ),
    "human_robot/sidestep": ("human_robot", {"walker": "sidestep", "max_time": 4.0}, ALL, "SameStep"),
    "human_robot/sidestep_time": (
        "human_robot",
        {"walker": "sidestep", "sidestep_time": 0.5, "human_start": (-1.0, 0.0), "max_time": 4.0},
        ALL,
        "NextStep",
    ),
    # the falsifier's human: each step a random s ∈ [−1, 1] set on both (run_side_by_side)
    "human_robot/external": ("human_robot", {"walker": "external", "max_time": 3.0}, set(), "NextStep"),
}


@pytest.fixture(scope="module")
def value_functions():
    return {name: load_value_function(name) for name in ("air3d", "three_vehicle")}


def resolve(kwargs: dict, value_functions: dict) -> dict:
    if "value_function" in kwargs:
        kwargs = {**kwargs, "value_function": value_functions[kwargs["value_function"]]}
    return kwargs


def make_pair(env_id: str, kwargs: dict, num_envs: int, mode: str = "NextStep"):
    sync = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    native = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    return sync, native


def assert_infos_agree(expected: dict, got: dict, loose: set[str], where: str) -> None:
    assert set(expected) == set(got), f"{where}: keys differ: {set(expected) ^ set(got)}"
    for key, value in expected.items():
        other = got[key]
        if isinstance(value, dict):
            assert_infos_agree(value, other, loose, f"{where}/{key}")
            continue
        assert value.dtype == other.dtype and value.shape == other.shape, f"{where}: {key}"
        if value.dtype == object:
            for a, b in zip(value, other, strict=True):
                if isinstance(a, np.ndarray):
                    a, b = a.astype(np.float64), b.astype(np.float64)
                    tolerance = 1e-6 if "*" in loose else 0.0  # final_obs: float32 observations
                    np.testing.assert_allclose(a, b, rtol=0, atol=tolerance, err_msg=f"{where}: {key}")
                else:
                    assert a == b, f"{where}: {key}: {a!r} != {b!r}"
        elif value.dtype == bool or np.issubdtype(value.dtype, np.integer) or not (key in loose or "*" in loose):
            np.testing.assert_array_equal(value, other, err_msg=f"{where}: {key}")
        else:
            np.testing.assert_allclose(value, other, rtol=0, atol=TOLERANCE, err_msg=f"{where}: {key}")


def run_side_by_side(sync, native, loose: set[str], steps: int, seed: int = 7) -> int:
    """Step both with the same seeded random actions; return how many episodes ended."""
    obs_tolerance = 1e-6 if "*" in loose else 0.0
    reward_tolerance = TOLERANCE if ("reward" in loose or "*" in loose) else 0.0
    expected_obs, expected_info = sync.reset(seed=seed)
    obs, info = native.reset(seed=seed)
    np.testing.assert_array_equal(expected_obs, obs)
    assert_infos_agree(expected_info, info, loose, "reset")
    rng = np.random.default_rng(seed)
    space = sync.single_action_space
    external = getattr(getattr(native, "single_env", None), "walker", None) == "external"
    adversary = np.random.default_rng(seed + 1)
    ended = 0
    for step in range(steps):
        actions = rng.uniform(space.low, space.high, (sync.num_envs, *space.shape)).astype(np.float32)
        if external:  # the external walker's s, set on each single env and on the vector env alike
            inputs = adversary.uniform(-1.0, 1.0, sync.num_envs)
            for sub_env, value in zip(sync.envs, inputs, strict=True):
                sub_env.unwrapped.set_adversary_input(value)
            native.set_adversary_inputs(inputs)
        expected = sync.step(actions)
        got = native.step(actions)
        np.testing.assert_allclose(expected[0], got[0], rtol=0, atol=obs_tolerance, err_msg=f"obs at step {step}")
        np.testing.assert_allclose(expected[1], got[1], rtol=0, atol=reward_tolerance, err_msg=f"reward at {step}")
        np.testing.assert_array_equal(expected[2], got[2], err_msg=f"terminated at step {step}")
        np.testing.assert_array_equal(expected[3], got[3], err_msg=f"truncated at step {step}")
        assert_infos_agree(expected[4], got[4], loose, f"step {step}")
        ended += int(np.sum(expected[2] | expected[3]))
    return ended


#: opponents and walkers that steer by ``math.atan2`` in the single env and ``np.arctan2`` in the
#: vector env: whether the two round alike depends on the CPU (numpy dispatches arctan2 to SIMD
#: kernels, AVX-512 among them, that differ from libm's by one ulp), so their cases compare within
#: the tolerance on every CPU, not only where the two happen to agree
ATAN2_STEERED = {"pure_pursuit", "arc_pursuit", "sidestep"}


def test_every_case_steered_by_atan2_is_compared_within_the_tolerance():
    steered = [
        case
        for case, (_, kwargs, _, _) in CASES.items()
        if {kwargs.get("pursuer"), kwargs.get("walker")} & ATAN2_STEERED
    ]
    assert len(steered) == 6
    assert all(CASES[case][2] is ALL for case in steered), [case for case in steered if CASES[case][2] is not ALL]


@pytest.mark.parametrize("case", list(CASES))
def test_the_vector_env_runs_the_episodes_of_single_envs(case, value_functions):
    scenario, kwargs, loose, mode = CASES[case]
    sync, native = make_pair(ENV_IDS[scenario], resolve(kwargs, value_functions), 3, mode)
    ended = run_side_by_side(sync, native, loose, steps=250)
    assert ended >= 3, "the run must cross episode ends (autoreset)"
    sync.close()
    native.close()


class HeldTurn:
    """A custom opponent (no batched rule) with a state of its own: a turn rate held for a few steps."""

    def reset(self, env, rng):
        self.held = float(rng.uniform(-3, 3))

    def act(self, env):
        if env.np_random.uniform() < 0.2:
            self.held = float(env.np_random.uniform(-3, 3))
        return np.array([self.held])


class Ramp(BetaSchedule):
    """A custom schedule (no batched form): a random slope per episode."""

    def reset(self, rng, duration):
        self.slope = rng.uniform(-2.0, 2.0)

    def __call__(self, t):
        return np.clip(self.nominal + self.slope * np.array([t]), self.low, self.high)


def test_custom_opponents_and_schedules_run_per_sub_env_with_the_same_episodes():
    """Each single env gets its own opponent and schedule objects; the vector env plays a copy of its
    ones per sub-env."""
    system = safe_envs.get_system("air3d")

    def kwargs():
        return {"pursuer": HeldTurn(), "beta_schedule": Ramp(system.beta_low, system.beta_high, [1.0])}

    sync = gym.vector.SyncVectorEnv([lambda: gym.make("ParamAir3D-v0", max_time=0.2, **kwargs()) for _ in range(3)])
    native = gym.make_vec(
        "ParamAir3D-v0", num_envs=3, vectorization_mode="vector_entry_point", max_time=0.2, **kwargs()
    )
    assert run_side_by_side(sync, native, HYPOT_KEYS["air3d"], steps=200) >= 3


def test_batched_schedules_match_each_episodes_schedule():
    """Every kind of β schedule, drawn per episode and evaluated in one call, gives the schedule's own β(t)."""
    env = ParamAir3DEnv(beta_schedule="random", dt=0.01, max_time=1.0)
    batch = ScheduleBatch(env.schedule, 60, env.dt, env.max_steps)
    copies = []
    rng = np.random.default_rng(0)
    for index in range(60):
        env.schedule.reset(rng, env.max_time)
        batch.capture(index)
        copies.append(env.schedule.active.__class__.__name__)
        steps = np.arange(env.max_steps + 1)
        expected = np.stack([env.schedule(step * env.dt) for step in steps])
        np.testing.assert_array_equal(batch(np.full(len(steps), index), steps), expected)
    assert len(set(copies)) == 3, "all three random kinds were drawn"


@pytest.mark.parametrize("scenario", sorted(ENV_IDS))
def test_reset_seeding_autoreset_and_info(scenario):
    spec = safe_envs.get_scenario(scenario)
    kwargs = {"max_time": 0.1} if scenario != "rocket_landing" else {"landing_deadline": 0.1}
    envs = gym.make_vec(spec.env_id, num_envs=4, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(envs.unwrapped, ParamVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.observation_space.shape == (4, *envs.single_observation_space.shape)

    obs, info = envs.reset(seed=11)
    assert envs.observation_space.contains(obs)
    assert envs.unwrapped.np_random_seeds == (11, 12, 13, 14)
    again, _ = envs.reset(seed=[11, 12, 13, 14])
    np.testing.assert_array_equal(obs, again)
    other, _ = envs.reset(seed=12)
    np.testing.assert_array_equal(obs[1:], other[:3])  # sub-env i is seeded with seed + i
    assert not np.array_equal(obs[0], other[0])
    single = gym.make(spec.env_id, **kwargs)
    np.testing.assert_array_equal(single.reset(seed=13)[0], other[1])

    envs.reset(seed=11)
    for key in ("cost", "clearance", "beta", "state", "time", spec.failure_key, spec.success_key):
        assert key in info and info[f"_{key}"].all() and len(info[key]) == 4, key
    actions = np.zeros((4, *envs.single_action_space.shape), np.float32)
    ended = np.zeros(4, dtype=bool)
    for _ in range(200):
        obs, reward, terminated, truncated, info = envs.step(actions)
        assert info["cost"].dtype == np.float64 and info[spec.failure_key].dtype == bool
        if ended.any():  # NEXT_STEP: the ended sub-envs have just been reset
            assert np.all(reward[ended] == 0) and not np.any(terminated[ended] | truncated[ended])
            np.testing.assert_array_equal(info["time"][ended], 0.0)
            np.testing.assert_array_equal(envs.unwrapped.steps[ended], 0)
            if "control" in info:
                assert not info["_control"][ended].any(), "a reset has no control in its info"
            break
        ended = terminated | truncated
    else:
        pytest.fail("no episode ended")
    envs.close()


def test_disabled_autoreset_needs_a_masked_reset():
    envs = gym.make_vec(
        "ParamAir3D-v0", num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode="Disabled", max_time=0.01
    )
    envs.reset(seed=0)
    steps = 0
    while True:
        _, _, terminated, truncated, _ = envs.step(np.zeros((3, 1), np.float32))
        steps += 1
        if np.any(terminated | truncated):
            break
    done = terminated | truncated
    with pytest.raises(RuntimeError, match="reset_mask"):
        envs.step(np.zeros((3, 1), np.float32))
    before = envs.unwrapped.relative.copy()
    _, info = envs.reset(options={"reset_mask": done})
    np.testing.assert_array_equal(info["_time"], done)
    np.testing.assert_array_equal(envs.unwrapped.relative[~done], before[~done])
    envs.step(np.zeros((3, 1), np.float32))
    envs.close()


@pytest.mark.parametrize("scenario", sorted(ENV_IDS))
def test_render_shows_sub_env_zero(scenario):
    env_id = ENV_IDS[scenario]
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    single = gym.make(env_id, render_mode="rgb_array")
    envs.reset(seed=5)
    single.reset(seed=5)
    np.testing.assert_array_equal(envs.render(), single.render())
    action = np.zeros(single.action_space.shape, np.float32)
    for _ in range(3):
        envs.step(np.stack([action, action]))
        single.step(action)
    frame = envs.render()
    assert frame.shape == (*single.unwrapped.screen_size[::-1], 3)
    np.testing.assert_array_equal(frame, single.render())
    envs.close()
    single.close()


@pytest.mark.parametrize("scenario", sorted(ENV_IDS))
def test_the_batched_safety_interface_matches_the_single_envs(scenario):
    env_id = ENV_IDS[scenario]
    vf = load_value_function(scenario)
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point").unwrapped
    singles = [gym.make(env_id).unwrapped for _ in range(3)]
    envs.reset(seed=2)
    rng = np.random.default_rng(0)
    for index, single in enumerate(singles):
        single.reset(seed=2 + index)
    for _ in range(5):
        actions = rng.uniform(
            envs.single_action_space.low, envs.single_action_space.high, (3, *envs.single_action_space.shape)
        )
        envs.step(actions.astype(np.float32))
        for single, action in zip(singles, actions.astype(np.float32), strict=True):
            single.step(action)
    np.testing.assert_array_equal(envs.safety_states(), np.stack([s.safety_state() for s in singles]))
    np.testing.assert_array_equal(envs.betas, np.stack([s.beta for s in singles]))
    np.testing.assert_array_equal(envs.nominal_filter_betas(), np.stack([s.nominal_filter_beta() for s in singles]))
    horizon = envs.safety_horizon
    if isinstance(horizon, np.ndarray):
        np.testing.assert_array_equal(horizon, [s.safety_horizon for s in singles])
    else:
        assert horizon == singles[0].safety_horizon
    for name in ("safety_offset", "tube_is_unsafe", "action_is_control", "reaction_margin", "motion_model"):
        assert getattr(envs, name) == getattr(singles[0], name, getattr(envs, name)), name
    if envs.motion_model is not None:
        np.testing.assert_array_equal(envs.motion_states(), np.stack([s.motion_state() for s in singles]))

    # the value function at the states and β both expose: one query for the vector env, one per single env
    query = vf.with_options(clamp_beta=True)
    values, gradients = query.value_and_gradient(envs.safety_states(), envs.betas, horizon=envs.safety_horizon)
    for index, single in enumerate(singles):
        params = np.asarray(single.beta, dtype=np.float64).reshape(1, -1)
        value, gradient = query.value_and_gradient(single.safety_state()[None], params, horizon=single.safety_horizon)
        assert abs((values[index] - envs.safety_offset) - (value[0] - single.safety_offset)) < 1e-5
        np.testing.assert_allclose(gradients[index], gradient[0], atol=1e-5 * (1 + np.abs(gradient).max()))
    # from the same gradients, the same actions
    expected = np.stack([s.action_from_gradient(g, s.beta) for s, g in zip(singles, gradients, strict=True)])
    safe = envs.actions_from_gradients(gradients, envs.betas)
    np.testing.assert_allclose(safe, expected, rtol=0, atol=1e-6)
    assert safe.shape == (3, *envs.single_action_space.shape)


def test_bad_input_is_refused_with_the_single_envs_words():
    envs = gym.make_vec("ParamAir3D-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(gym.error.ResetNeeded):
        envs.step(np.zeros((2, 1), np.float32))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        envs.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match=r"sub-envs \[1\]"):
        envs.step(np.array([[0.0], [np.nan]], np.float32))
    with pytest.raises(ValueError, match="unknown reset options"):
        envs.reset(options={"pursuer": (0, 0, 0)})
    with pytest.raises(TypeError, match="reset_mask"):
        envs.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec("ParamAir3D-v0", num_envs=0, vectorization_mode="vector_entry_point")
    obs, info = envs.reset(options={"relative": (0.6, -0.3, 1.5), "evader": (0.25, -0.25, 1.5)})
    np.testing.assert_array_equal(info["state"], [[0.6, -0.3, 1.5]] * 2)
    envs.close()


def test_make_vec_builds_the_native_env_by_default_and_from_the_scenario_spec():
    assert isinstance(gym.make_vec("ParamRocketLanding-v0", num_envs=2).unwrapped, ParamVectorEnv)
    spec = safe_envs.get_scenario("air3d")
    envs = spec.make_vector_env(4, value_function=load_value_function("air3d"))
    assert envs.num_envs == 4 and envs.unwrapped.worst_case
    assert envs.unwrapped.dt == spec.eval_env_kwargs["dt"]
    envs.close()
