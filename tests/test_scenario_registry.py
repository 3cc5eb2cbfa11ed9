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
