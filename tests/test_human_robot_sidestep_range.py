"""The ``"sidestep"`` walker's range: an env argument, honoured by the single and the vector env.

``-v0``'s walker chases within ``SIDESTEP_RANGE`` (1 m), as before the argument; ``-v1``'s range
is the reach of the widest tube its filter queries plus one step's closing, from the env's and the
system's own constants.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from test_native_vector_envs import make_pair

import safe_envs
from safe_envs.envs.human_robot_walker import SIDESTEP_RANGE, V1_SIDESTEP_RANGE, widest_tube_reach
from safe_envs.scenarios import older_version_chosen

V0_ID = safe_envs.get_scenario("human_robot").env_id
V1_ID = safe_envs.get_scenario("human_robot").version_id("v1")


def _make(env_id: str, **kwargs):
    with older_version_chosen():  # -v0 is out of date, on purpose
        return gym.make(env_id, **kwargs).unwrapped


def _chase_record(env, seed: int, episodes: int = 6) -> np.ndarray:
    """Per step of random-turning robots: the robot–human distance before the step and whether the
    walker headed for the robot in it (its chase count rose and its heading is the bearing)."""
    rng = np.random.default_rng(seed)
    rows = []
    for episode in range(episodes):
        env.reset(seed=seed + episode, options={"human": (-1.0, 0.0)})
        for _ in range(int(env.max_time / env.dt)):
            offset = env.robot[:2] - env.human
            distance, bearing = float(np.hypot(*offset)), math.atan2(offset[1], offset[0])
            chased = env.sidestep_steps
            *_, terminated, truncated, _ = env.step(rng.uniform(-2.0, 2.0, 1).astype(np.float32))
            chasing = env.sidestep_steps == chased + 1.0
            if chasing:
                assert abs(math.remainder(env.human_heading - bearing, math.tau)) < 1e-9
            rows.append((distance, chasing))
            if terminated or truncated:
                break
    return np.array(rows)


@pytest.mark.parametrize(
    ("env_id", "kwargs", "expected_range"),
    [
        (V0_ID, {"walker": "sidestep"}, 1.0),
        (V0_ID, {"walker": "sidestep", "sidestep_range": 1.5}, 1.5),
        (V1_ID, {"sidestep_time": None, "sidestep_within_arc": False}, V1_SIDESTEP_RANGE),
    ],
)
def test_the_walker_heads_for_the_robot_exactly_while_it_is_within_the_range(env_id, kwargs, expected_range):
    env = _make(env_id, max_time=6.0, **kwargs)
    assert env.sidestep_range == expected_range
    distance, chasing = _chase_record(env, seed=20).T
    chasing = chasing.astype(bool)
    np.testing.assert_array_equal(chasing, distance < expected_range)
    # the record is no trivial one: chases and walks on both sides of the range's edge
    assert np.any(chasing & (distance > expected_range - 0.3)) and np.any(~chasing & (distance < expected_range + 0.3))
    if expected_range > SIDESTEP_RANGE:  # chases -v0's walker would not start
        assert np.any(chasing & (distance >= SIDESTEP_RANGE))


def test_v0_keeps_its_one_metre_walker_bit_for_bit():
    """-v0's default range is SIDESTEP_RANGE = 1 m: its sidestep episodes are those of an env
    given that range explicitly, float for float, and differ from a wider range's."""
    assert safe_envs.envs.human_robot.ParamHumanRobotEnv().sidestep_range == SIDESTEP_RANGE == 1.0

    def episode(**kwargs):
        env = _make(V0_ID, walker="sidestep", max_time=4.0, **kwargs)
        observations = [env.reset(seed=7)[0]]
        for _ in range(80):
            observations.append(env.step(np.array([0.5], dtype=np.float32))[0])
        return np.array(observations)

    default = episode()
    np.testing.assert_array_equal(default, episode(sidestep_range=1.0))
    assert not np.array_equal(default, episode(sidestep_range=1.5))


def test_the_v1_range_is_the_widest_queried_tube_reach_plus_one_step_of_closing():
    env = _make(V1_ID)
    system = env.system
    # the widest tube the filter queries: the human's disc grown at its top speed over the look-ahead
    assert env.safety_horizon == env.lookahead <= system.horizon
    _, radii = system.tube_ball(np.zeros((1, 3)), np.array([env.lookahead]))
    reach = env.collision_radius + float(radii[0, 0])
    assert widest_tube_reach(env.lookahead) == pytest.approx(reach, abs=1e-12)
    closing = (system.speed + env.motion_model.speed) * env.dt
    assert env.sidestep_range == pytest.approx(reach + closing, abs=1e-12)
    assert env.sidestep_range == pytest.approx(1.06, abs=1e-12)
    assert gym.spec(V1_ID).kwargs["sidestep_range"] == env.sidestep_range
    # -v0's 1 m is that reach itself: its chase starts on the widest tube's edge
    assert SIDESTEP_RANGE == pytest.approx(reach, abs=1e-12)


def chases_in_lockstep(sync, native, seed: int, steps: int) -> float:
    """Step a SyncVectorEnv of single envs and the native vector env with the same random turn
    rates: their observations and their chase counts must agree at every step. Returns the
    longest chase (steps) seen."""
    sync.reset(seed=seed)
    native.reset(seed=seed)
    rng = np.random.default_rng(seed)
    longest = 0.0
    for step in range(steps):
        actions = rng.uniform(-2.0, 2.0, (sync.num_envs, 1)).astype(np.float32)
        expected, got = sync.step(actions), native.step(actions)
        np.testing.assert_allclose(expected[0], got[0], rtol=0, atol=1e-6, err_msg=f"obs at step {step}")
        chased = np.array([env.unwrapped.sidestep_steps for env in sync.envs])
        np.testing.assert_array_equal(native.unwrapped.sidestep_steps, chased)
        longest = max(longest, float(chased.max()))
    return longest


def test_the_vector_env_honours_the_range_as_the_single_envs():
    sync, native = make_pair(V0_ID, {"walker": "sidestep", "sidestep_range": 1.5, "max_time": 5.0}, 4)
    assert native.unwrapped.single_env.sidestep_range == 1.5
    assert chases_in_lockstep(sync, native, seed=31, steps=200) > 0
    sync.close()
    native.close()


@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_a_bad_sidestep_range_is_refused(value):
    with pytest.raises(ValueError, match="sidestep_range"):
        _make(V1_ID, sidestep_range=value)


def test_the_tube_reach_refuses_a_time_to_go_beyond_the_model():
    with pytest.raises(ValueError, match="time_to_go"):
        widest_tube_reach(2.0)
