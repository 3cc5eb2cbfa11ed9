"""SB3 on a native vector env: ``VectorEnvAdapter`` keeps SB3's VecEnv contract, runs the episodes
of a ``DummyVecEnv`` of single envs, and trains PPO and SAC under the vector filter.

**Same episodes.** The training stack over the native vector env (:func:`make_vector_env`: vector
env, vector filter, episode statistics, [−1, 1] actions, adapter, ``VecMonitor``) and the one over
N single envs (:func:`make_env` in a ``DummyVecEnv``), seeded alike, take the same random actions
across several episode ends. Observations, dones, ``TimeLimit.truncated``, terminal observations,
the filter's flags and the episodes' safety figures agree exactly; rewards and returns within
float32 rounding. The sub-envs are the same bits as the single envs (random pursuers:
``tests/test_native_vector_envs.py``); the filter's V comes from one batched query instead of N,
which may round differently in float32 (``tests/test_vector_filter.py``), so V agrees within 1e-5.
"""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from filters import SafetyFilterVectorWrapper, load_value_function
from filters.rl.agents import VectorUnitBoxActions, algorithm_class
from filters.rl.env_factories import make_env, make_vector_env
from filters.rl.train_agent import train
from filters.rl.vec_env import SAFETY_INFO_KEYS, VectorEnvAdapter
from safe_envs import get_scenario

torch.set_num_threads(1)

NUM_ENVS = 3
SHORT = {"pursuer": "random", "max_time": 0.1}  # Air3D: 20-step episodes, the sub-envs the single envs' bits
COMPARED = (*SAFETY_INFO_KEYS, "collision", "missed", "value")


def random_actions(steps: int, num_envs: int, dim: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, num_envs, dim)).astype(np.float32)


def test_the_adapter_keeps_the_vec_env_contract(vf):
    venv = make_vector_env("air3d", "adaptive", vf, 4, normalize_actions=True, env_kwargs=SHORT)
    adapter = venv.venv
    assert isinstance(adapter, VectorEnvAdapter) and venv.num_envs == 4
    space = venv.observation_space
    assert venv.action_space.shape == (1,) and np.all(venv.action_space.high == 1.0)
    venv.seed(3)
    assert adapter._seeds == [3, 4, 5, 6]
    obs = venv.reset()
    assert adapter._seeds == [None] * 4, "seeds are used once"
    assert obs.shape == (4, *space.shape) and obs.dtype == space.dtype
    assert all(space.contains(row) for row in obs)
    assert adapter.env.unwrapped.np_random_seeds == (3, 4, 5, 6)
    ended = 0
    for actions in random_actions(45, 4, 1):
        obs, rewards, dones, infos = venv.step(actions)
        assert obs.shape == (4, *space.shape) and obs.dtype == space.dtype
        assert rewards.shape == (4,) and rewards.dtype == np.float32
        assert dones.shape == (4,) and dones.dtype == bool
        assert isinstance(infos, list) and len(infos) == 4
        for env, (info, done) in enumerate(zip(infos, dones, strict=True)):
            assert isinstance(info["TimeLimit.truncated"], bool)
            assert isinstance(info["filter_active"], bool) and isinstance(info["cost"], float)
            assert {"collision", "goal_reached", "applied_action", "agent_applied_action"} <= set(info)
            assert "value" not in info and "state" not in info, "only the safety signals, by default"
            assert ("terminal_observation" in info) == done
            assert ("safety_episode" in info) == done == ("episode" in info)
            if done:
                terminal = info["terminal_observation"]
                assert terminal.shape == space.shape and space.contains(terminal)
                assert not np.array_equal(terminal, obs[env]), "the new episode's first obs is returned"
        ended += int(dones.sum())
    assert ended >= 8, "the run crosses episode ends"
    # per-sub-env state by row; the rest belongs to the vector env as a whole
    relative = adapter.env.unwrapped.relative
    np.testing.assert_array_equal(venv.get_attr("relative", [2])[0], relative[2])
    assert venv.get_attr("max_steps") == [20] * 4 and venv.get_attr("mode", [1]) == ["adaptive"]
    venv.set_attr("steps", 5, indices=[0])
    assert adapter.env.unwrapped.steps[0] == 5
    with pytest.raises(AttributeError, match="read-only"):
        venv.set_attr("betas", 0.5, indices=[0])
    with pytest.raises(ValueError, match="all sub-envs"):
        venv.set_attr("max_steps", 30, indices=[1])
    with pytest.raises(ValueError, match="indices=None"):
        venv.env_method("safety_states", indices=[0])
    states = venv.env_method("safety_states")
    assert len(states) == 4 and states[0].shape == (4, 3)
    assert venv.env_is_wrapped(SafetyFilterVectorWrapper) == [True] * 4
    assert venv.env_is_wrapped(Monitor) == [False] * 4
    with pytest.raises(AttributeError, match="no attribute"):
        venv.get_attr("no_such_thing")
    venv.close()


def test_the_adapter_needs_a_same_step_reset_and_one_options_dict():
    envs = gym.make_vec("ParamAir3D-v0", num_envs=2, vectorization_mode="vector_entry_point", **SHORT)
    with pytest.raises(ValueError, match="SameStep"):
        VectorEnvAdapter(envs)
    envs = gym.make_vec(
        "ParamAir3D-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="SameStep", **SHORT
    )
    adapter = VectorEnvAdapter(envs, info_keys=["cost"])
    adapter.set_options([{"evader": (0.0, 0.0, 0.0)}, {}])
    with pytest.raises(ValueError, match="one options dict"):
        adapter.reset()
    adapter.set_options({"evader": (0.0, -0.5, 0.0)})
    obs = adapter.reset()
    np.testing.assert_allclose(obs[:, 4:6], [[0.0, -0.5]] * 2)
    _, _, _, infos = adapter.step(np.zeros((2, 1), np.float32))
    assert set(infos[0]) == {"TimeLimit.truncated", "cost"}, "only the keys asked for"


def test_frames_come_from_the_vector_env():
    envs = gym.make_vec(
        "ParamAir3D-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        autoreset_mode="SameStep",
        render_mode="rgb_array",
        **SHORT,
    )
    adapter = VectorEnvAdapter(envs)
    adapter.reset()
    frames = adapter.get_images()
    assert len(frames) == 1, "a native vector env draws sub-env 0"
    assert adapter.render().shape == frames[0].shape and frames[0].ndim == 3
    adapter.close()


def single_stack(scenario, filter_mode, vf, env_kwargs, threshold=None):
    return DummyVecEnv(
        [
            lambda: make_env(scenario, filter_mode, vf, 0.25, threshold, normalize_actions=True, env_kwargs=env_kwargs)
            for _ in range(NUM_ENVS)
        ]
    )


@pytest.mark.parametrize(
    "scenario, filter_mode, env_kwargs",
    [
        ("air3d", "adaptive", SHORT),
        ("air3d", "none", SHORT),
        ("rocket_landing", "adaptive", {}),
    ],
)
def test_the_vector_stack_runs_the_episodes_of_single_envs(scenario, filter_mode, env_kwargs):
    vf = load_value_function(scenario)
    failure = get_scenario(scenario).failure_key
    physical = gym.make(get_scenario(scenario).env_id).action_space
    span = float(np.max(physical.high - physical.low))
    expected_env = single_stack(scenario, filter_mode, vf, env_kwargs)
    got_env = make_vector_env(
        scenario, filter_mode, vf, NUM_ENVS, 0.25, normalize_actions=True, env_kwargs=env_kwargs, info_keys=COMPARED
    )
    assert got_env.action_space == expected_env.action_space
    expected_env.seed(11)
    got_env.seed(11)
    np.testing.assert_array_equal(expected_env.reset(), got_env.reset())
    ended = overridden = 0
    for step, actions in enumerate(random_actions(120, NUM_ENVS, got_env.action_space.shape[0], seed=5)):
        e_obs, e_rewards, e_dones, e_infos = expected_env.step(actions)
        g_obs, g_rewards, g_dones, g_infos = got_env.step(actions)
        where = f"step {step}"
        np.testing.assert_array_equal(e_dones, g_dones, err_msg=where)
        np.testing.assert_allclose(e_obs, g_obs, rtol=0, atol=1e-6, err_msg=where)
        np.testing.assert_allclose(e_rewards, g_rewards, rtol=1e-6, atol=1e-6, err_msg=where)
        for env, (e, g) in enumerate(zip(e_infos, g_infos, strict=True)):
            assert e["TimeLimit.truncated"] == g["TimeLimit.truncated"], where
            assert e["cost"] == g["cost"] and e[failure] == g[failure], where
            if filter_mode != "none":
                assert e["filter_active"] == g["filter_active"], f"{where}, sub-env {env}"
                assert e["value"] == pytest.approx(g["value"], abs=1e-5)
                # within 1e-6 of the action range (float32 V and ∇V from one batched query)
                np.testing.assert_allclose(e["applied_action"], g["applied_action"], rtol=0, atol=1e-6 * span)
                np.testing.assert_allclose(e["agent_applied_action"], g["agent_applied_action"], rtol=0, atol=2e-6)
                overridden += int(g["filter_active"])
            if e_dones[env]:
                np.testing.assert_allclose(e["terminal_observation"], g["terminal_observation"], atol=1e-6)
                assert e["safety_episode"] == g["safety_episode"], where
                assert e["episode"]["l"] == g["episode"]["l"]
                assert e["episode"]["r"] == pytest.approx(float(g["episode"]["r"]), abs=1e-4)
        ended += int(e_dones.sum())
    assert ended >= 3, "the run must cross episode ends"
    if filter_mode != "none":
        assert overridden, "the filter never intervened: the comparison would prove little"
    expected_env.close()
    got_env.close()


def test_a_sync_vector_env_of_single_envs_gives_dummy_vec_envs_episodes_bit_for_bit(vf):
    """The adapter's own bookkeeping (autoreset, terminal observations, info) on a SyncVectorEnv."""
    sync = gym.make_vec(
        "ParamAir3D-v0",
        num_envs=NUM_ENVS,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": "SameStep"},
        **SHORT,
    )
    got_env = VectorEnvAdapter(sync, info_keys="all")
    expected_env = DummyVecEnv([lambda: gym.make("ParamAir3D-v0", **SHORT) for _ in range(NUM_ENVS)])
    expected_env.seed(2)
    got_env.seed(2)
    np.testing.assert_array_equal(expected_env.reset(), got_env.reset())
    ended = 0
    for actions in random_actions(50, NUM_ENVS, 1, seed=1) * 4.0:
        e_obs, e_rewards, e_dones, e_infos = expected_env.step(actions)
        g_obs, g_rewards, g_dones, g_infos = got_env.step(actions)
        np.testing.assert_array_equal(e_obs, g_obs)
        np.testing.assert_array_equal(e_rewards, g_rewards)
        np.testing.assert_array_equal(e_dones, g_dones)
        for e, g in zip(e_infos, g_infos, strict=True):
            assert set(e) == set(g)
            for key, value in e.items():
                np.testing.assert_array_equal(value, g[key], err_msg=key)
        ended += int(e_dones.sum())
    assert ended >= 3


def test_disabled_autoreset_gives_the_same_steps_as_same_step():
    def adapter(mode):
        envs = gym.make_vec(
            "ParamAir3D-v0", num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", autoreset_mode=mode, **SHORT
        )
        return VecMonitor(VectorEnvAdapter(VectorUnitBoxActions(envs)))

    same, disabled = adapter("SameStep"), adapter("Disabled")
    same.seed(4)
    disabled.seed(4)
    np.testing.assert_array_equal(same.reset(), disabled.reset())
    for actions in random_actions(45, NUM_ENVS, 1, seed=2):
        expected, got = same.step(actions), disabled.step(actions)
        for a, b in zip(expected[:3], got[:3], strict=True):
            np.testing.assert_array_equal(a, b)
        for e, g in zip(expected[3], got[3], strict=True):
            assert set(e) == set(g)
            assert e["cost"] == g["cost"] and e["collision"] == g["collision"]
            if "terminal_observation" in e:
                np.testing.assert_array_equal(e["terminal_observation"], g["terminal_observation"])
                assert e["episode"]["r"] == g["episode"]["r"]


def test_sac_stores_the_applied_action_from_the_vector_filter(vf):
    env = make_vector_env("air3d", "adaptive", vf, 2, threshold=0.3, normalize_actions=True)  # the filter intervenes
    agent = algorithm_class("sac")("MlpPolicy", env, learning_starts=10_000, seed=0, device="cpu")
    applied = []

    class Record(BaseCallback):
        def _on_step(self):
            applied.append([(info["filter_active"], info["agent_applied_action"]) for info in self.locals["infos"]])
            return True

    agent.learn(total_timesteps=120, callback=Record())
    stored = agent.replay_buffer.actions[: len(applied)]
    checked = 0
    for step, row in enumerate(applied):
        for env_index, (active, agent_applied) in enumerate(row):
            if active:
                np.testing.assert_allclose(stored[step, env_index], agent_applied, atol=1e-5)
                checked += 1
    assert checked, "the filter never intervened: the test would prove nothing"


def progress_rows(out):
    with open(out / "tb" / "progress.csv") as handle:
        return list(csv.DictReader(handle))


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_ppo_and_sac_train_on_the_vector_env_with_monitor_and_safety_scalars(tmp_path, algo):
    kwargs = {"n_steps": 40, "batch_size": 80} if algo == "ppo" else {"learning_starts": 40, "batch_size": 32}
    summary = train(
        "air3d", algo, "adaptive", 320, tmp_path, n_envs=4, progress=False, algo_kwargs=kwargs, env_kwargs=SHORT
    )
    assert summary["vector"] == "native" and summary["timesteps"] >= 320
    assert summary["episodes"] >= summary["timesteps"] // 20, "every episode (20 steps at most) is counted"
    assert np.isfinite(summary["mean_return_last_100"])
    rows = progress_rows(tmp_path)
    logged = [row for row in rows if row.get("rollout/ep_rew_mean")]
    assert logged, "SB3's Monitor statistics (ep_info_buffer) reach the logger"
    assert float(logged[-1]["rollout/ep_len_mean"]) == pytest.approx(20.0)
    safety = [row for row in rows if row.get("safety/episode_cost")]
    assert safety and all(0.0 <= float(row["safety/filtered_fraction"]) <= 1.0 for row in safety)
    assert int(float(safety[-1]["safety/episodes_total"])) <= summary["episodes"]
