"""The ``-v1`` ids: the same env classes with other defaults; ``-v0`` keeps its own.

Each ``-v1`` env passes Gymnasium's and Stable-Baselines3's env checkers, its native vector env
runs the episodes of N single ``-v1`` envs, its starts satisfy its start rule, and the scenario
registry knows both ids. ``-v0``'s registered defaults are none (the classes' own), and the
classes' defaults are those of ``-v0`` before ``-v1`` was added.
"""

from __future__ import annotations

import inspect
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_human_robot_sidestep_range import chases_in_lockstep
from test_native_vector_envs import make_pair, run_side_by_side

import safe_envs
from safe_envs.envs.human_robot_steering import human_robot_task_policy
from safe_envs.envs.versions import V1_DEFAULTS

SCENARIOS = ("air3d", "rocket_landing", "human_robot", "three_vehicle")
V1_IDS = {name: safe_envs.get_scenario(name).version_id("v1") for name in SCENARIOS}

#: the constructor defaults of -v0 as they were before -v1 (the arguments -v1 sets)
V0_DEFAULTS = {
    "air3d": {"dt": 0.0025, "max_time": 1.0, "beta_schedule": "random", "start_radii": (0.4, 1.0)},
    "rocket_landing": {"beta_schedule": "random", "drift_time": 0.5, "start_low": None, "start_high": None},
    "human_robot": {
        "robot_policy": "pass_behind",
        "walker": None,
        "beta_schedule": "constant",
        "sidestep_time": None,
        "sidestep_range": 1.0,
        "sidestep_within_arc": False,
        "human_start": (-1.6, 0.0),
        "max_time": 8.0,
    },
    "three_vehicle": {
        "pursuer_heading_spread": math.pi,
        "beta_schedule": "random",
        "radii_jump": (0.5, 1.0),
        "start_clearance": None,
    },
}


def constructor_defaults(scenario: str) -> dict:
    entry_point = gym.spec(safe_envs.get_scenario(scenario).env_id).entry_point
    module, _, name = entry_point.partition(":")
    cls = getattr(__import__(module, fromlist=[name]), name)
    return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_v0_keeps_the_old_defaults_and_v1_sets_only_arguments_of_the_same_class(scenario):
    spec = safe_envs.get_scenario(scenario)
    assert spec.env_id.endswith("-v0") and gym.spec(spec.env_id).kwargs == {}
    defaults = constructor_defaults(scenario)
    for key, value in V0_DEFAULTS[scenario].items():
        assert defaults[key] == value, (scenario, key)
    v1 = gym.spec(V1_IDS[scenario])
    assert v1.entry_point == gym.spec(spec.env_id).entry_point
    assert v1.vector_entry_point == gym.spec(spec.env_id).vector_entry_point
    assert v1.kwargs == V1_DEFAULTS[scenario] == spec.version_overrides(V1_IDS[scenario])
    assert set(v1.kwargs) <= set(defaults)
    assert any(defaults[key] != value for key, value in v1.kwargs.items())


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_v0_draws_the_starts_of_its_class_defaults(scenario):
    """``-v0`` draws what the classes draw with nothing passed (the -v0 of before -v1)."""
    spec = safe_envs.get_scenario(scenario)
    entry_point = gym.spec(spec.env_id).entry_point
    module, _, name = entry_point.partition(":")
    cls = getattr(__import__(module, fromlist=[name]), name)
    env = gym.make(spec.env_id).unwrapped
    bare = cls()
    for seed in (0, 1, 17):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs, bare.reset(seed=seed)[0])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_each_v1_env_passes_the_gymnasium_and_sb3_checkers(scenario):
    env = gym.make(V1_IDS[scenario])
    check_env(env.unwrapped, skip_render_check=False)
    sb3_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_each_v1_vector_env_runs_the_episodes_of_single_v1_envs(scenario):
    kwargs = {"max_time": 1.0} if scenario in ("human_robot", "three_vehicle") else {}
    sync, native = make_pair(V1_IDS[scenario], kwargs, 3, "NextStep")
    assert type(native.unwrapped).__name__.endswith("VectorEnv")
    run_side_by_side(sync, native, {"*"}, steps=120)
    sync.close()
    native.close()


def test_the_air3d_v1_pursuer_starts_at_least_half_a_metre_away():
    env = gym.make(V1_IDS["air3d"]).unwrapped
    distances = []
    for seed in range(300):
        env.reset(seed=seed)
        distances.append(math.hypot(*env.relative[:2]))
    assert 0.5 <= min(distances) and max(distances) <= 1.0
    assert min(distances) < 0.55  # the annulus is covered, not a ring at its edge
    assert env.dt == 0.005 and env.max_time == 2.0


def test_the_rocket_v1_starts_in_its_box_beside_the_pad_and_the_pad_slides_early():
    env = gym.make(V1_IDS["rocket_landing"]).unwrapped
    low, high = (
        np.array(V1_DEFAULTS["rocket_landing"]["start_low"]),
        np.array(V1_DEFAULTS["rocket_landing"]["start_high"]),
    )
    states = []
    for seed in range(300):
        env.reset(seed=seed)
        states.append(env.state.copy())
    states = np.array(states)
    assert np.all(states >= low) and np.all(states <= high)
    assert np.all(states[:, 1] > env.system.pad_height)  # none starts landed
    env.reset(seed=0)
    pad = [env.schedule(t)[0] for t in (0.0, 0.25, 0.5)]
    assert pad[0] > -1.0 and -12.0 < pad[1] < -8.0 and pad[2] < -18.0  # halfway at 0.25 s


def test_the_three_vehicle_v1_pursuer_heads_along_the_lanes():
    env = gym.make(V1_IDS["three_vehicle"]).unwrapped
    headings = []
    for seed in range(300):
        env.reset(seed=seed)
        headings.append(env.state[8])
    along = np.abs(np.sin(np.array(headings)))
    assert np.all(along <= math.sin(math.pi / 6) + 1e-12)
    east = np.cos(np.array(headings)) > 0
    assert 0.3 < east.mean() < 0.7  # both directions


def test_the_three_vehicle_v1_starts_clear_the_jumped_radii_driving_straight():
    from safe_envs.envs.three_vehicle_arguments import straight_line_clearance

    env = gym.make(V1_IDS["three_vehicle"]).unwrapped
    jumped = env.system.collision_radii(np.full(3, env.radii_jump[1]))  # 0.453 m after the jump
    clear = V1_DEFAULTS["three_vehicle"]["start_clearance"]

    def clearances(core, seeds):
        result = []
        for seed in seeds:
            core.reset(seed=seed)
            result.append(straight_line_clearance(core.state, jumped, core.system.speed, core.system.horizon))
        return np.array(result)

    assert clear == 0.1 and np.all(clearances(env, range(200)) >= clear)
    # the same box without the rule: a share of its starts pass within the jumped radii plus 0.1 m
    bare = gym.make(V1_IDS["three_vehicle"], start_clearance=None).unwrapped
    assert 0.2 < np.mean(clearances(bare, range(200)) < clear) < 0.7
    # an explicit start is taken as it is, even one the rule would not draw
    state = np.array([-0.8, 0.6, 0.0, 0.8, -0.6, 3.0, -0.8, 0.2, 0.0])
    assert straight_line_clearance(state, jumped, env.system.speed, env.system.horizon) < 0
    env.reset(seed=0, options={"state": state})
    np.testing.assert_allclose(env.state, state)


def test_the_three_vehicle_v0_pursuer_heading_is_uniform_as_before():
    env = gym.make(safe_envs.get_scenario("three_vehicle").env_id).unwrapped
    headings = []
    for seed in range(300):
        env.reset(seed=seed)
        headings.append(env.state[8])
    assert np.mean(np.abs(np.sin(headings)) > 0.9) > 0.2


def test_the_human_robot_v1_task_policy_heads_for_the_goal_whatever_the_human():
    v0, v1 = gym.make("ParamHumanRobot-v0").unwrapped, gym.make(V1_IDS["human_robot"]).unwrapped
    for env in (v0, v1):
        env.reset(seed=3, options={"robot": (0.0, -0.5, math.pi / 2), "human": (0.0, 0.3)})
    # the human stands ahead on the way: the v0 robot passes behind it, the v1 robot keeps straight on
    assert abs(float(human_robot_task_policy([v1], np.zeros((1, 13)))[0, 0])) < 1e-6
    assert abs(float(human_robot_task_policy([v0], np.zeros((1, 13)))[0, 0])) > 0.1
    assert v1.robot_policy == "goal_seeking" and v0.robot_policy == "pass_behind"


def _walk_beside(sidestep_time, steps: int = 60):
    """The human at (−0.5, 0) with the robot 0.8 m north of it, driving straight west: per step the
    human's observed heading, its bearing to the robot and to its goal, the belief, the chase time
    and the human's distance to its goal. The chase is the straight one (``sidestep_within_arc``
    off; -v1's own keeps to the admitted arc: test_human_robot_chase_within_arc.py)."""
    env = gym.make(V1_IDS["human_robot"], sidestep_time=sidestep_time, sidestep_within_arc=False).unwrapped
    env.reset(seed=5, options={"robot": (-0.5, 0.8, math.pi), "human": (-0.5, 0.0), "belief": 0.9})
    rows = []
    for _ in range(steps):
        to_robot = math.atan2(env.robot[1] - env.human[1], env.robot[0] - env.human[0])
        to_goal = float(env.system.goal_heading(env.human))
        env.step(np.zeros(1, dtype=np.float32))
        goal_distance = float(np.linalg.norm(env.human_goal - env.human))
        rows.append((env.human_heading, to_robot, to_goal, env.belief, env.sidestep_steps, goal_distance))
    return np.array(rows)


def test_the_human_robot_v1_walker_leaves_the_prediction_for_a_second_then_walks_on_to_its_goal():
    """The v1 human, chasing straight, heads for the robot (within 1 m) for sidestep_time = 1 s, the belief falls;
    then it walks on to its goal (headings within the von Mises spread of its goal direction) and
    the belief recovers. Without the limit (-v0's sidestep walker) it keeps heading for the robot."""
    assert gym.spec(V1_IDS["human_robot"]).kwargs["sidestep_time"] == 1.0
    bounded, unbounded = _walk_beside(1.0), _walk_beside(None)
    heading, to_robot, to_goal, belief, chased, goal_distance = bounded.T
    off_robot = np.abs(np.angle(np.exp(1j * (heading - to_robot))))
    off_goal = np.abs(np.angle(np.exp(1j * (heading - to_goal))))
    assert np.all(off_robot[:20] < 1e-9) and np.all(off_goal[:20] > 0.5)  # 20 steps of 0.05 s at the robot
    np.testing.assert_array_equal(chased[19:], 20.0)
    assert belief[19] < 0.05  # the human left the prediction
    # back on its way: headings about its goal direction, 40 steps of 0.03 m bring it 1 m nearer
    assert np.mean(off_goal[20:]) < 0.4 and np.all(off_robot[20:] > 1.0)
    assert goal_distance[19] - goal_distance[-1] > 1.0
    assert belief[-1] > 0.9  # and the belief recovers
    _, robot_u, _, belief_u, chased_u, _ = unbounded.T
    np.testing.assert_allclose(unbounded[:, 0], robot_u, rtol=0, atol=1e-9)  # no limit: always at the robot
    assert chased_u[-1] == 60.0 and belief_u[-1] < 0.05


def test_the_human_robot_v1_vector_env_bounds_the_chase_as_the_single_envs():
    """Random robots against the v1 human (its chase cut to 0.5 s) over 5 s episodes: the vector
    env's chase times are the single envs' at every step, and some chases reach the limit and stop."""
    sync, native = make_pair(V1_IDS["human_robot"], {"max_time": 5.0, "sidestep_time": 0.5}, 4, "NextStep")
    assert chases_in_lockstep(sync, native, seed=11, steps=300) == 10.0  # 0.5 s of 0.05 s steps
    sync.close()
    native.close()


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("ParamAir3D-v1", {"start_radii": (0.2, 1.0)}),
        ("ParamRocketLanding-v1", {"start_low": (0, 0, 0), "start_high": (1, 1, 1)}),
        ("ParamHumanRobot-v1", {"robot_policy": "pass_in_front"}),
        ("ParamHumanRobot-v1", {"sidestep_time": -1.0}),
        ("ParamHumanRobot-v1", {"sidestep_time": math.inf}),
        ("ParamHumanRobot-v1", {"sidestep_within_arc": "yes"}),
        ("ParamThreeVehicle-v1", {"pursuer_heading_spread": 0.0}),
        ("ParamThreeVehicle-v1", {"radii_jump": (0.5, 2.0)}),
    ],
)
def test_bad_start_rules_and_schedules_are_refused(env_id, kwargs):
    with pytest.raises(ValueError):
        gym.make(env_id, **kwargs)


def test_the_scenario_registry_knows_both_ids():
    """(Removing a variant that shares them keeps both: tests/test_scenario_registry.py.)"""
    air3d = safe_envs.get_scenario("air3d")
    assert air3d.env_ids == ("ParamAir3D-v0", "ParamAir3D-v1")
    assert air3d.version_id("v0") == "ParamAir3D-v0" and air3d.version_overrides("ParamAir3D-v0") == {}
    with pytest.raises(ValueError, match="no env version"):
        air3d.version_id("v7")


def test_the_tools_make_v0_without_gymnasiums_out_of_date_warning():
    import warnings

    spec = safe_envs.get_scenario("rocket_landing")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        spec.make_env().close()
        spec.make_vector_env(2).close()
