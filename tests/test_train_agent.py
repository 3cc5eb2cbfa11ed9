"""Training SB3 agents under the filter: the workflow runs, logs safety, and SAC learns from applied actions."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from filters import SafetyFilterWrapper, load_value_function
from filters.rl.agents import agent_policy, load_agent, rescale_to_unit_box
from filters.rl.env_factories import make_env
from filters.rl.episode_statistics import SafetyEpisodeStats
from filters.rl.train_agent import train
from safe_envs.scenarios import scenario_names

torch.set_num_threads(1)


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


@pytest.mark.parametrize("algo, vector", [("ppo", "native"), ("sac", "native"), ("ppo", "single")])
def test_train_writes_agent_summary_and_logs(tmp_path, algo, vector):
    kwargs = {"n_steps": 64, "batch_size": 64} if algo == "ppo" else {"learning_starts": 50, "batch_size": 32}
    summary = train(
        "air3d", algo, "adaptive", 256, tmp_path, n_envs=2, progress=False, algo_kwargs=kwargs, vector=vector
    )
    assert summary["timesteps"] >= 256 and summary["vector"] == vector
    assert 0 <= summary["failures_from_safe_starts"] <= summary["failures_during_training"]
    assert summary["safe_start_episodes"] <= summary["episodes"]
    assert json.loads((tmp_path / "summary.json").read_text())["algo"] == algo
    assert (tmp_path / "agent.zip").exists()
    assert any((tmp_path / "tb").iterdir())
    agent = load_agent(tmp_path)
    action, _ = agent.predict(np.zeros((3, 9), dtype=np.float32), deterministic=True)
    assert action.shape == (3, 1)
    # both algorithms act in [−1, 1]; the saved agent's policy acts in the env's units
    assert summary["normalized_actions"] is True
    assert agent.action_space.low.tolist() == [-1.0] and agent.action_space.high.tolist() == [1.0]
    core = gym.make("ParamAir3D-v0").unwrapped
    physical = agent_policy(tmp_path)([core], np.zeros((3, 9), dtype=np.float32))
    np.testing.assert_allclose(rescale_to_unit_box(physical, core.action_space), action, atol=1e-6)


@pytest.mark.parametrize("normalize_actions", [False, True])
def test_sac_replay_buffer_holds_the_applied_action(tmp_path, vf, normalize_actions):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from filters.rl.agents import algorithm_class

    # a wide margin (0.3): the filter intervenes
    env = DummyVecEnv([lambda: make_env("air3d", "adaptive", vf, threshold=0.3, normalize_actions=normalize_actions)])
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
    physical = env.envs[0].unwrapped.action_space
    for i in active:
        # the applied action is in the env's units; the buffer holds it in the agent's
        in_agent_units = rescale_to_unit_box(applied[i][1], physical) if normalize_actions else applied[i][1]
        np.testing.assert_allclose(stored[i], agent.policy.scale_action(in_agent_units), atol=1e-5)


def test_ppo_acts_in_the_unit_box_and_the_env_sees_physical_thrust():
    from filters.rl.agents import rescale_from_unit_box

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


@pytest.mark.parametrize("scenario", scenario_names())
def test_every_scenario_acts_in_the_unit_box_above_the_filter(scenario):
    """The RescaleAction sits above the filter, so that the filter judges the env's own units."""
    env = make_env(scenario, "adaptive", load_value_function(scenario), normalize_actions=True)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    stack = [env]
    while isinstance(stack[-1], gym.Wrapper):
        stack.append(stack[-1].env)
    rescale = [i for i, layer in enumerate(stack) if isinstance(layer, gym.wrappers.RescaleAction)]
    safety_filter = [i for i, layer in enumerate(stack) if isinstance(layer, SafetyFilterWrapper)]
    assert len(rescale) == 1 and len(safety_filter) == 1
    assert rescale[0] < safety_filter[0], [type(layer).__name__ for layer in stack]
    assert not np.all(stack[safety_filter[0]].action_space.high == 1.0), "the filter sees the env's bounds"


@pytest.mark.parametrize("max_time", [0.2, 0.02])
def test_a_radii_jump_into_the_tube_ends_recoverability_in_training_statistics(max_time):
    """The radii jump after the first step puts seed 20045's start (just outside the tube at β = 0)
    inside the tube at β = 1 and leaves seed 20066's (far outside) outside; at max_time 0.02 s the
    episodes end on the jump's step, so the final state and β (``final_info``) decide."""
    from gymnasium.vector import AutoresetMode

    from filters.guard.convention import CONVENTION_QUERY, safety_convention
    from filters.rl.episode_statistics import VectorSafetyEpisodeStats

    vf = load_value_function("three_vehicle")
    settings = {"start_clearance": None, "radii_jump": (0.02, 1.0), "pursuer": "straight", "max_time": max_time}
    envs = gym.make_vec(
        "ParamThreeVehicle-v1",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        **settings,
    )
    stats = VectorSafetyEpisodeStats(envs, "collision", value_function=vf)
    stats.reset(seed=[20045, 20066])
    convention = safety_convention(vf, envs.single_env)
    query = vf.with_options(**CONVENTION_QUERY)
    rows = np.arange(2)
    at_start = convention.vector_margins(query, envs, rows, np.zeros((2, 3)))
    jumped = convention.vector_margins(query, envs, rows, np.ones((2, 3)))
    assert stats.started_safe.all() and jumped[0] < 0 < jumped[1] and at_start[0] > 0
    episodes = {}
    while len(episodes) < 2:
        _, _, terminated, truncated, infos = stats.step(np.zeros((2, 2), dtype=np.float32))
        for row in np.flatnonzero(terminated | truncated):
            episodes.setdefault(int(row), infos["safety_episode"][row])
    assert episodes[0]["recoverable"] is False and episodes[1]["recoverable"] is True
    assert all(e["started_safe"] for e in episodes.values())
    envs.close()
