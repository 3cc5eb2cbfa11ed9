"""Stable-Baselines3 agents and the filter: the SAC variant that learns from applied actions,
saving and loading, and a saved agent as a batched policy for the rollout evaluation.

How the learner sees the filtered action: SB3 stores the action the *policy* chose. For
on-policy PPO that is right (the filter is part of the environment the policy acts in, and the
likelihood ratios need the policy's own sample). Off-policy SAC stores the action the filter
*applied* (:class:`FilteredSAC`), so that the replay buffer holds transitions that really happened.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv
from gymnasium.wrappers import vector as vector_wrappers
from stable_baselines3 import PPO, SAC

ALGORITHMS = ("ppo", "sac")


class FilteredSAC(SAC):
    """SAC that stores the action the safety filter applied, where it intervened: in the agent's
    units, which are [−1, 1] where the agent acts through :class:`UnitBoxActions`."""

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        active = [index for index, info in enumerate(infos) if info.get("filter_active")]
        if active:
            buffer_action = np.array(buffer_action, copy=True)
            applied = np.stack(
                [np.asarray(infos[i].get("agent_applied_action", infos[i]["applied_action"])) for i in active]
            )
            buffer_action[active] = self.policy.scale_action(applied)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)


def algorithm_class(name: str) -> type:
    """PPO, or SAC learning from applied actions."""
    if name == "ppo":
        return PPO
    if name == "sac":
        return FilteredSAC
    raise ValueError(f"unknown algorithm {name!r}; expected one of {ALGORITHMS}")


def acts_in_unit_box(space: gym.Space) -> bool:
    """Whether a Box action space already is [−1, 1]ⁿ."""
    return bool(np.all(space.low == -1.0) and np.all(space.high == 1.0))


def rescale_from_unit_box(actions: np.ndarray, space: gym.Space) -> np.ndarray:
    """Map actions in [−1, 1] onto the Box ``space`` (what ``RescaleAction`` does in training)."""
    unit = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    return (space.low + (unit + 1.0) * 0.5 * (space.high - space.low)).astype(np.float32)


def rescale_to_unit_box(actions: np.ndarray, space: gym.Space) -> np.ndarray:
    """Map actions in the Box ``space`` onto [−1, 1], the inverse of :func:`rescale_from_unit_box`."""
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    unit = 2.0 * (np.asarray(actions, dtype=np.float64) - low) / (high - low) - 1.0
    return np.clip(unit, -1.0, 1.0).astype(np.float32)


class UnitBoxActions(gym.wrappers.RescaleAction):
    """The agent acts in [−1, 1]ⁿ, rescaled onto the wrapped env's Box. Placed above a safety
    filter, so that the filter judges actions in the env's units.

    Where the filter reports its decision (``filtered_action``, in the wrapped env's units), the
    step's info also gets ``agent_applied_action``: that decision in [−1, 1], the action an
    off-policy learner stores (:class:`FilteredSAC`).
    """

    def __init__(self, env: gym.Env):
        unit = np.ones(env.action_space.shape, dtype=np.float32)
        super().__init__(env, -unit, unit)

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        if "filtered_action" in info:
            info["agent_applied_action"] = rescale_to_unit_box(info["filtered_action"], self.env.action_space)
        return observation, reward, terminated, truncated, info


class VectorUnitBoxActions(vector_wrappers.RescaleAction):
    """:class:`UnitBoxActions` for a vector env: the agents act in [−1, 1]ⁿ, rescaled onto the
    wrapped vector env's Box for the whole batch at once. Placed above a
    :class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper`, so that the filter judges
    actions in the env's units; where the filter reports ``filtered_action``, the info also gets
    ``agent_applied_action`` (that decision in [−1, 1], with the same mask).
    """

    def __init__(self, env: VectorEnv):
        unit = np.ones(env.single_action_space.shape, dtype=np.float32)
        super().__init__(env, -unit, unit)

    def actions(self, actions: np.ndarray) -> np.ndarray:
        """The single wrapper's affine map, on the batch (it acts elementwise)."""
        return self.wrapper.func(np.asarray(actions))

    def step(self, actions):
        observations, rewards, terminated, truncated, infos = super().step(actions)
        if "filtered_action" in infos and infos["filtered_action"].dtype != object:
            space = self.env.single_action_space
            infos["agent_applied_action"] = rescale_to_unit_box(infos["filtered_action"], space)
            infos["_agent_applied_action"] = infos["_filtered_action"]
        return observations, rewards, terminated, truncated, infos


def _agent_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / "agent.zip"
    if not path.exists():
        raise FileNotFoundError(f"no saved agent at {path}")
    return path


def _summary(path: Path) -> dict[str, Any]:
    summary = path.parent / "summary.json"
    return json.loads(summary.read_text()) if summary.exists() else {}


def load_agent(path: str | Path) -> Any:
    """Load a saved agent (PPO or SAC) from its zip file or its training folder."""
    path = _agent_file(path)
    return algorithm_class(_summary(path).get("algo", "ppo")).load(path, device="cpu")


def agent_policy(path: str | Path) -> Callable[[list[Any], np.ndarray], np.ndarray]:
    """A saved agent as a batched, deterministic policy in the env's units."""
    file = _agent_file(path)
    agent = load_agent(file)
    normalized = bool(_summary(file).get("normalized_actions"))

    def act(cores: list[Any], observations: np.ndarray) -> np.ndarray:
        actions, _ = agent.predict(observations, deterministic=True)
        if normalized:  # trained in [−1, 1] (see filters.rl.env_factories.make_env)
            return rescale_from_unit_box(actions, cores[0].action_space)
        return np.asarray(actions, dtype=np.float32)

    return act
