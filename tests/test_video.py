"""Videos of filtered rollouts with Gymnasium's RecordVideo (the ``video`` extra installs MoviePy).

The file is read back: it must hold one frame per state of the episode (the reset and every
step), at the env's screen size and frame rate, showing what the env renders, and the picture
must move.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo

from filters import SafetyFilterWrapper, load_value_function

pytest.importorskip("moviepy", reason="pip install -e '.[video]'")
imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("imageio_ffmpeg")

SCENARIOS = {"ParamAir3D-v0": "air3d", "ParamRocketLanding-v0": "rocket_landing"}
#: mean absolute difference (0–255) the lossy encoding may add to a frame as a whole ...
FRAME_TOLERANCE = 4.0
#: ... and to the pixels that change over the episode (edges, where encoding errs most)
MOVING_TOLERANCE = 12.0


def make_env(env_id: str, vf) -> gym.Env:
    kwargs = {"value_function": vf} if SCENARIOS[env_id] == "air3d" else {}
    return gym.make(env_id, render_mode="rgb_array", max_time=0.3, **kwargs)


def mean_difference(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a.astype(np.float64) - b.astype(np.float64))))


@pytest.mark.parametrize("env_id", list(SCENARIOS))
def test_record_video_writes_an_mp4_of_a_filtered_episode(tmp_path, env_id):
    vf = load_value_function(SCENARIOS[env_id])
    filtered = SafetyFilterWrapper(make_env(env_id, vf), vf)
    env = RecordVideo(filtered, str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        steps += 1
        done = terminated or truncated
        assert "filter_active" in info
    core = env.unwrapped
    end = core.render()  # what the last step showed
    width, height = core.screen_size
    env.close()
    reference = make_env(env_id, vf)
    reference.reset(seed=0)
    start = reference.render()  # what the reset showed
    reference.close()

    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    reader = imageio.get_reader(str(videos[0]), format="ffmpeg")
    assert reader.get_meta_data()["fps"] == pytest.approx(core.metadata["render_fps"])
    frames = np.stack([frame for frame in reader])  # (list(reader) asks the reader for an endless length)
    reader.close()
    assert frames.shape == (steps + 1, height, width, 3)  # the reset's frame and one per step

    moving = np.any(start != end, axis=-1)
    assert moving.mean() > 1e-3, "the picture must change over the episode"
    for frame, own, other in ((frames[0], start, end), (frames[-1], end, start)):
        assert mean_difference(frame, own) < FRAME_TOLERANCE
        assert mean_difference(frame[moving], own[moving]) < MOVING_TOLERANCE
        assert mean_difference(frame[moving], other[moving]) > 3 * MOVING_TOLERANCE  # start and end not swapped
