"""The adversary's channel of the native vector envs (safe_envs.vector.adversary), and the generic
env of a system without a scenario env (safe_envs.envs.system_env, safe_envs.vector.system_env)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from safe_envs.envs.system_env import SystemEnv
from safe_envs.systems.air3d import Air3D
from safe_envs.vector.air3d import Air3DVectorEnv
from safe_envs.vector.human_robot import HumanRobotVectorEnv
from safe_envs.vector.rocket_landing import RocketLandingVectorEnv
from safe_envs.vector.system_env import SystemVectorEnv
from safe_envs.vector.three_vehicle import ThreeVehicleVectorEnv


@pytest.mark.parametrize("env_class", [Air3DVectorEnv, ThreeVehicleVectorEnv])
def test_the_adversarys_disturbance_replaces_the_opponent_and_is_saturated(env_class):
    """The disturbance set through the channel drives the step (saturated by the pursuer's set),
    not the env's pure-pursuit opponent; None hands the pursuer back."""
    envs = env_class(3, pursuer="pure_pursuit", beta_schedule="constant")
    envs.reset(seed=4)
    system = envs.system
    wanted = np.array([[-50.0], [0.3], [50.0]])  # beyond the set at both ends, and inside it
    before, params = envs.system_states(), envs.betas
    actions = np.zeros((3, system.control_dim))
    envs.set_adversary_inputs(wanted)
    envs.step(actions)
    applied = system.disturbance_set.project(wanted, before, params)
    assert applied[0, 0] < 0.3 < applied[2, 0] and applied[1, 0] == 0.3
    expected = system.euler_step(before, system.control_set.project(actions, before, params), applied, params, envs.dt)
    assert np.array_equal(envs.system_states(), expected)
    envs.set_adversary_inputs(None)
    state = envs.system_states()
    envs.step(actions)
    pursued = system.euler_step(state, actions, applied, params, envs.dt)
    assert not np.array_equal(envs.system_states(), pursued)  # the opponent plays again


@pytest.mark.parametrize("env_class", [Air3DVectorEnv, RocketLandingVectorEnv, ThreeVehicleVectorEnv])
def test_the_adversarys_beta_is_read_by_the_step_and_held_against_the_schedule(env_class):
    envs = env_class(2, beta_schedule="random_drift")
    envs.reset(seed=1)
    system = envs.system
    betas = np.tile(system.beta_low + 0.3 * (system.beta_high - system.beta_low), (2, 1))
    envs.set_adversary_betas(betas)
    assert np.array_equal(envs.betas, betas)  # the next decision reads it
    for _ in range(5):
        _, _, _, _, info = envs.step(np.zeros((2, system.control_dim)))
        assert np.array_equal(info["beta"], betas)
    envs.set_adversary_betas(None)
    _, _, _, _, info = envs.step(np.zeros((2, system.control_dim)))
    assert not np.array_equal(info["beta"], betas)  # the drift again
    with pytest.raises(ValueError, match="one row per sub-env"):
        envs.set_adversary_betas(betas[:1])


def test_channels_an_env_has_not_are_refused():
    rocket = RocketLandingVectorEnv(2)
    with pytest.raises(ValueError, match="has no disturbance"):
        rocket.set_adversary_inputs(np.zeros((2, 1)))
    human = HumanRobotVectorEnv(2)
    with pytest.raises(ValueError, match="derives β from its state"):
        human.set_adversary_betas(np.zeros((2, 3)))
    with pytest.raises(NotImplementedError, match="integrates no state"):
        human.system_states()
    air = Air3DVectorEnv(2)
    with pytest.raises(ValueError, match="NaN or infinite"):
        air.set_adversary_inputs(np.array([[np.nan], [0.0]]))


def test_a_held_horizon_replaces_the_countdown_until_released():
    envs = RocketLandingVectorEnv(2, landing_deadline=1.0)
    envs.reset(seed=0)
    envs.step(np.zeros((2, 2)))
    assert np.allclose(envs.safety_horizon, 0.99)
    envs.hold_safety_horizon(0.25)
    assert envs.safety_horizon == 0.25
    envs.hold_safety_horizon(None)
    assert envs.safety_horizon is None  # the model's horizon
    envs.hold_safety_horizon(None, held=False)
    assert np.allclose(envs.safety_horizon, 0.99)
    air = Air3DVectorEnv(2)
    air.hold_safety_horizon(0.5)
    assert air.safety_horizon == 0.5


def test_held_episodes_step_on_past_a_collision_without_a_reset():
    envs = Air3DVectorEnv(2, autoreset_mode=AutoresetMode.NEXT_STEP, beta_schedule="constant")
    envs.reset(seed=0)
    envs.hold_episodes()
    envs.place(np.array([[0.05, 0.0, 0.0], [0.9, 0.0, 0.0]]))  # the first inside the capture radius
    envs.set_adversary_inputs(np.zeros((2, 1)))
    _, _, terminated, _, _ = envs.step(np.zeros((2, 1)))
    assert terminated.tolist() == [True, False]
    stepped = envs.system_states()
    envs.step(np.zeros((2, 1)))
    assert envs.steps.tolist() == [2, 2]  # no reset: the episode goes on
    assert np.linalg.norm(envs.system_states()[0, :2] - stepped[0, :2]) < 0.1


def test_the_generic_vector_env_is_its_single_env_n_times():
    """SystemVectorEnv's sub-env i seeded with seed + i steps as a SystemEnv with that seed, the
    adversary's disturbance given to both."""
    system = Air3D(pursuer_turn_rate=0.7)
    envs = SystemVectorEnv(3, system=system, dt=0.01, max_time=0.2)
    singles = [SystemEnv(system, dt=0.01, max_time=0.2) for _ in range(3)]
    envs.reset(seed=5)
    envs.hold_episodes()  # a single env, too, steps on past its episode's end
    for i, single in enumerate(singles):
        single.reset(seed=5 + i)
    rng = np.random.default_rng(0)
    for _ in range(10):
        actions = rng.uniform(-5, 5, (3, 1))
        disturbances = rng.uniform(-1, 1, (3, 1))
        envs.set_adversary_inputs(disturbances)
        observations, _, terminated, _, info = envs.step(actions)
        for i, single in enumerate(singles):
            single.set_adversary_input(disturbances[i])
            single_obs, _, single_terminated, _, single_info = single.step(actions[i])
            assert np.array_equal(observations[i], single_obs) and terminated[i] == single_terminated
            assert info["clearance"][i] == single_info["clearance"]


def test_reset_alike_is_one_reset_copied_with_a_generator_per_sub_env():
    envs = ThreeVehicleVectorEnv(4, pursuer="random")
    envs.reset_alike(seed=3)
    assert np.all(envs.state == envs.state[0]) and np.all(envs.goals == envs.goals[0])
    seeded = ThreeVehicleVectorEnv(4, pursuer="random")
    seeded.reset(seed=3)
    assert np.array_equal(envs.state[0], seeded.state[0])  # sub-env 0's reset, as reset(seed=3) gives it
    assert envs.np_random_seeds == seeded.np_random_seeds
    draws = [generator.uniform() for generator in envs.np_randoms]  # one generator per sub-env
    assert len(set(draws)) == 4
    envs.place(seeded.state, seeded.betas)
    assert np.array_equal(envs.system_states(), seeded.system_states()) and envs.steps.tolist() == [0] * 4
