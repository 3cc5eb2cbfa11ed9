"""The engine of the falsifier's closed loop (filters.assurance.engine): a native vector env under
SafetyFilterVectorWrapper, the adversary's inputs through the env's channel."""

from __future__ import annotations

import numpy as np
import pytest

from filters import load_value_function
from filters.assurance.engine import closed_loop_env
from filters.assurance.simulator import FilteredLoop, rollout
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from safe_envs.scenarios import get_system
from safe_envs.systems.air3d import Air3D
from safe_envs.vector.air3d import Air3DVectorEnv
from safe_envs.vector.rocket_landing import RocketLandingVectorEnv
from safe_envs.vector.system_env import SystemVectorEnv
from safe_envs.vector.three_vehicle import ThreeVehicleVectorEnv


def test_the_engine_steps_the_scenarios_env_and_the_generic_one_for_other_systems(air3d):
    assert type(closed_loop_env(get_system("air3d"), 2, 0.01, 10)) is Air3DVectorEnv
    assert type(closed_loop_env(get_system("rocket_landing"), 2, 0.01, 10)) is RocketLandingVectorEnv
    assert type(closed_loop_env(get_system("three_vehicle"), 2, 0.02, 10)) is ThreeVehicleVectorEnv
    assert type(closed_loop_env(Air3D(pursuer_turn_rate=0.5), 2, 0.01, 10)) is SystemVectorEnv
    assert type(closed_loop_env(get_system("human_robot"), 2, 0.01, 10)) is SystemVectorEnv


def test_a_rollout_is_the_filtered_vector_env_stepped_with_the_adversarys_inputs(air3d):
    """rollout's figures are those of SafetyFilterVectorWrapper over the air3d vector env, with the
    disturbance and β given through the adversary's channel, step by step."""
    rng = np.random.default_rng(2)
    starts = rng.uniform([-0.8, -0.8, -np.pi], [0.8, 0.8, np.pi], (6, 3))
    params = rng.uniform(air3d.system.beta_low, air3d.system.beta_high, (6, 1))
    disturbances = rng.uniform(-1.5, 1.5, (6, 20, 1))
    found = rollout(air3d, starts, params, disturbances, horizon_s=0.2, dt=0.01)

    envs = Air3DVectorEnv(6, dt=0.01, max_time=0.2, beta_schedule="constant")
    envs.reset(seed=9)
    envs.hold_episodes()
    filtered = SafetyFilterVectorWrapper(envs, air3d)
    envs.place(starts, params)
    targets = [air3d.system.target(envs.system_states(), params)]
    for step in range(20):
        envs.set_adversary_betas(params)
        envs.set_adversary_inputs(disturbances[:, step])
        filtered.step(np.zeros((6, 1)))
        targets.append(air3d.system.target(envs.system_states(), params))
    assert np.array_equal(found.targets, np.stack(targets, axis=1))
    assert np.array_equal(found.outcome, np.min(found.targets, axis=1))


def test_the_stand_in_loops_name_is_deprecated(air3d):
    import filters.assurance.simulator as simulator

    with pytest.warns(DeprecationWarning, match="ClosedLoop is deprecated"):
        assert simulator.ClosedLoop is FilteredLoop
    assert not hasattr(simulator, "_Core") and not hasattr(simulator, "_CoreBatch")


def test_the_generic_env_tells_the_filter_that_beta_follows_the_adversary_not_the_opponent(monkeypatch):
    """The human's FRT on the generic env: β (position, belief) is the adversary's schedule, so the
    filter plans against β as it is (no opponent steps), as the loop before the engine did; an env
    whose opponent moves β by its admitted inputs gets the reachable β planned against."""
    from filters.assurance.simulator import make_closed_loop
    from safe_envs.envs.system_env import SystemEnv

    human = load_value_function("human_robot")
    args = (human, "zero", "default", None, 0.5, 0.01, 50, None)
    assert make_closed_loop(*args).safety_filter.opponent_steps == 0
    monkeypatch.setattr(SystemEnv, "opponent_moves_beta", True)
    assert make_closed_loop(*args).safety_filter.opponent_steps > 0


def test_the_vector_wrapper_takes_a_built_filter_or_settings_not_both(air3d):
    from filters.guard.safety_filter import SafetyFilter

    built = SafetyFilter(air3d, mode="nominal")
    wrapper = SafetyFilterVectorWrapper(Air3DVectorEnv(2), built)
    assert wrapper.safety_filter is built
    with pytest.raises(ValueError, match="not both"):
        SafetyFilterVectorWrapper(Air3DVectorEnv(2), built, mode="adaptive")
