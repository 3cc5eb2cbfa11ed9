"""Training SB3 agents under the filter: the workflow runs, logs safety, and SAC learns from applied actions."""

import json

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.rl.train_agent import SafetyEpisodeStats, load_agent, make_env, train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def vf():
    return load_value_function("air3d")


def test_episode_stats_report_failures_and_apply_the_intervention_penalty(vf):
    env = make_env("air3d", "adaptive", vf, intervention_penalty=0.5)
    stats = env.env
    assert isinstance(stats, SafetyEpisodeStats)
    env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.45, 0.0, np.pi)})
    _, reward, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["filter_active"]
    raw_env = make_env("air3d", "adaptive", vf)
    raw_env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.45, 0.0, np.pi)})
    _, raw_reward, _, _, _ = raw_env.step(np.zeros(1, dtype=np.float32))
    assert reward == pytest.approx(raw_reward - 0.5)
    unfiltered = make_env("air3d", "none", vf)
    unfiltered.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.3, 0.0, np.pi)})
    for _ in range(50):
        _, _, terminated, truncated, info = unfiltered.step(np.zeros(1, dtype=np.float32))
        if terminated or truncated:
            break
    assert info["safety_episode"]["failure"] and info["safety_episode"]["cost"] == 1.0
    assert info["safety_episode"]["started_safe"] is False, "a head-on start at 0.3 m is inside the tube"


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_writes_agent_summary_and_logs(tmp_path, algo):
    kwargs = {"n_steps": 64, "batch_size": 64} if algo == "ppo" else {"learning_starts": 50, "batch_size": 32}
    summary = train("air3d", algo, "adaptive", 256, tmp_path, n_envs=2, progress=False, algo_kwargs=kwargs)
    assert summary["timesteps"] >= 256
    assert 0 <= summary["failures_from_safe_starts"] <= summary["failures_during_training"]
    assert summary["safe_start_episodes"] <= summary["episodes"]
    assert json.loads((tmp_path / "summary.json").read_text())["algo"] == algo
    assert (tmp_path / "agent.zip").exists()
    assert any((tmp_path / "tb").iterdir())
    agent = load_agent(tmp_path)
    action, _ = agent.predict(np.zeros((3, 9), dtype=np.float32), deterministic=True)
    assert action.shape == (3, 1)


def test_sac_replay_buffer_holds_the_applied_action(tmp_path, vf):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from filters.rl.train_agent import algorithm_class

    env = DummyVecEnv([lambda: make_env("air3d", "adaptive", vf, threshold=0.3)])  # a wide margin: it intervenes
    agent = algorithm_class("sac")("MlpPolicy", env, learning_starts=10_000, seed=0, device="cpu")
    applied = []

    from stable_baselines3.common.callbacks import BaseCallback

    class Record(BaseCallback):
        def _on_step(self):
            info = self.locals["infos"][0]
            applied.append((info["filter_active"], info["applied_action"], info["policy_action"]))
            return True

    agent.learn(total_timesteps=200, callback=Record())
    stored = agent.replay_buffer.actions[:200, 0]
    active = [i for i, (flag, _, _) in enumerate(applied) if flag]
    assert active, "the filter never intervened: the test would prove nothing"
    for i in active:
        np.testing.assert_allclose(stored[i], agent.policy.scale_action(applied[i][1]), atol=1e-5)


def test_ppo_acts_in_the_unit_box_and_the_env_sees_physical_thrust():
    from filters.rl.train_agent import rescale_from_unit_box

    vf = load_value_function("rocket_landing")
    env = make_env("rocket_landing", "adaptive", vf, normalize_actions=True)
    assert env.action_space.low.tolist() == [-1.0, -1.0] and env.action_space.high.tolist() == [1.0, 1.0]
    env.reset(seed=0, options={"state": (0.0, 100.0, 0.0, 0.0, 0.0, 0.0)})
    _, _, _, _, info = env.step(np.array([0.0, 1.0], np.float32))
    np.testing.assert_allclose(info["policy_action"], [0.0, 250.0], atol=1e-3)  # the filter sees newtons
    physical = env.unwrapped.action_space
    np.testing.assert_allclose(rescale_from_unit_box([[-1, 0], [1, 0.5]], physical), [[-250, 0], [250, 125]])
    # Air3D's turn-rate box is not the unit box either: it is rescaled too
    assert make_env("air3d", "none", load_value_function("air3d"), normalize_actions=True).action_space.high[0] == 1.0
