"""The training envs, layered the same way for one env and for N in one native vector env.

:func:`make_env` builds one: the scenario's env, the safety filter (unless ``none``), the episode
safety figures (:mod:`filters.rl.episode_statistics`), the [−1, 1] actions and SB3's ``Monitor``.
:func:`make_vector_env` builds the same layers over the scenario's native vector env, under the
batched filter, for SB3 through :class:`~filters.rl.vec_env.VectorEnvAdapter` and ``VecMonitor``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

import safe_envs  # noqa: F401  (registers the scenarios)
from filters.guard.safety_filter import SafetyFilterWrapper
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.value_function import ValueFunction
from filters.rl.agents import UnitBoxActions, VectorUnitBoxActions, acts_in_unit_box
from filters.rl.episode_statistics import SafetyEpisodeStats, VectorSafetyEpisodeStats
from filters.rl.vec_env import VectorEnvAdapter
from safe_envs.scenarios import get_scenario

__all__ = ["make_env", "make_vector_env"]


def make_env(
    scenario: str,
    filter_mode: str,
    vf: ValueFunction | None,
    intervention_penalty: float = 0.0,
    threshold: float | None = None,
    normalize_actions: bool = False,
    env_kwargs: dict[str, Any] | None = None,
) -> gym.Env:
    """One training env: the scenario's env, the filter (unless ``none``), the safety statistics.

    ``normalize_actions`` lets the agent act in [−1, 1] (:class:`~filters.rl.agents.UnitBoxActions`
    above the filter: rescaled to the env's bounds before the filter sees the action), as SB3 asks
    of both algorithms: PPO's Gaussian policy starts with unit spread and cannot explore a ±250
    thrust box otherwise, and SAC's squashing maps onto [−1, 1]. ``env_kwargs`` override the
    scenario's env settings (e.g. a shorter ``max_time``).
    """
    from stable_baselines3.common.monitor import Monitor

    spec = get_scenario(scenario)
    env = spec.make_env(vf, **(env_kwargs or {}))
    if filter_mode != "none":
        env = SafetyFilterWrapper(env, vf, mode=filter_mode, threshold=threshold)
    env = SafetyEpisodeStats(env, spec.failure_key, intervention_penalty, vf, spec.success_key)
    if normalize_actions and not acts_in_unit_box(env.action_space):
        env = UnitBoxActions(env)
    return Monitor(env)


def make_vector_env(
    scenario: str,
    filter_mode: str,
    vf: ValueFunction | None,
    n_envs: int,
    intervention_penalty: float = 0.0,
    threshold: float | None = None,
    normalize_actions: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    info_keys: str | tuple[str, ...] = "safety",
) -> VecEnv:
    """N training envs in one native vector env, for SB3: the vector env (``SAME_STEP`` autoreset),
    the vector filter (unless ``none``), the safety statistics, the [−1, 1] actions above them
    (``normalize_actions``), :class:`~filters.rl.vec_env.VectorEnvAdapter` and ``VecMonitor``;
    the layers of :func:`make_env`, in the same order. ``info_keys``: what each step's per-env
    info holds (:class:`~filters.rl.vec_env.VectorEnvAdapter`)."""
    from stable_baselines3.common.vec_env import VecMonitor

    spec = get_scenario(scenario)
    envs = spec.make_vector_env(n_envs, vf, autoreset_mode=AutoresetMode.SAME_STEP, **(env_kwargs or {}))
    if filter_mode != "none":
        envs = SafetyFilterVectorWrapper(envs, vf, mode=filter_mode, threshold=threshold)
    envs = VectorSafetyEpisodeStats(envs, spec.failure_key, intervention_penalty, vf, spec.success_key)
    if normalize_actions and not acts_in_unit_box(envs.single_action_space):
        envs = VectorUnitBoxActions(envs)
    return VecMonitor(VectorEnvAdapter(envs, info_keys=info_keys))
