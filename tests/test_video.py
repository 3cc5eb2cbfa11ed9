"""Videos of filtered rollouts with Gymnasium's RecordVideo (the ``video`` extra installs MoviePy)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo

from filters import SafetyFilterWrapper, load_value_function

pytest.importorskip("moviepy", reason="pip install -e '.[video]'")


@pytest.mark.parametrize("env_id", ["ParamAir3D-v0", "ParamRocketLanding-v0"])
def test_record_video_writes_an_mp4_of_a_filtered_episode(tmp_path, env_id):
    scenario = {"ParamAir3D-v0": "air3d", "ParamRocketLanding-v0": "rocket_landing"}[env_id]
    vf = load_value_function(scenario)
    kwargs = {"value_function": vf} if scenario == "air3d" else {}
    env = gym.make(env_id, render_mode="rgb_array", max_time=0.3, **kwargs)
    env = RecordVideo(SafetyFilterWrapper(env, vf), str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        done = terminated or truncated
        assert "filter_active" in info
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
