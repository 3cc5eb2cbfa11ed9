"""Rendering outlives pygame's global state: an env's cached fonts and screens survive another
env's close(), a closed env reopens, and an unknown render mode is refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_envs


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_rendering_survives_another_envs_close_and_reopens_after_close(scenario):
    """pygame's state is global: an env's cached fonts and screens must outlive another env's close()."""
    env_id = safe_envs.get_scenario(scenario).env_id
    env, other = gym.make(env_id, render_mode="rgb_array"), gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    other.reset(seed=0)
    first = env.render()
    other.render()
    other.close()  # pygame.quit() for everyone
    np.testing.assert_array_equal(env.render(), first)
    check_env(env.unwrapped, skip_render_check=False)  # closes the env, as gymnasium's checker does
    assert env.render().shape == first.shape
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        gym.make(env_id, render_mode="bogus")
