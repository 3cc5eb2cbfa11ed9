"""Every shipped scenario is registered whole: its system, its env id, a demo and a training recipe."""

from __future__ import annotations

import gymnasium as gym
import pytest

import safe_envs


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_every_shipped_scenario_is_registered_with_a_demo_and_a_training_recipe(scenario):
    spec = safe_envs.get_scenario(scenario)
    assert spec.make_system().name == scenario
    assert spec.env_id in gym.registry
    assert spec.demo is not None and callable(spec.load_demo())
    assert spec.train_defaults["steps"] > 0


def test_removing_a_variant_keeps_the_env_it_shares_with_a_shipped_scenario():
    """A copy of Air3D under another name runs ParamAir3D-v0 and -v1; unregistering the copy leaves
    the ids to the shipped scenario (a plugin test that removed it broke every later gym.make)."""
    import dataclasses

    import gymnasium as gym

    import safe_envs

    air3d = safe_envs.get_scenario("air3d")

    def system():
        renamed = air3d.make_system()
        renamed.name = "air3d_variant_of_a_test"
        return renamed

    safe_envs.register_scenario(dataclasses.replace(air3d, name="air3d_variant_of_a_test", system=system))
    safe_envs.unregister_scenario("air3d_variant_of_a_test")
    assert "air3d_variant_of_a_test" not in safe_envs.scenario_names()
    assert air3d.env_ids == ("ParamAir3D-v0", "ParamAir3D-v1")
    for env_id in air3d.env_ids:  # every version's id stays
        assert env_id in gym.registry
        gym.make(env_id).close()
