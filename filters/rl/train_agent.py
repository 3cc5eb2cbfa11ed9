"""Train a Stable-Baselines3 agent under the safety filter.

    python -m filters.rl.train_agent --scenario air3d --algo ppo --filter adaptive --timesteps 100000 --out DIR

The agent acts in the scenario's environment (the same settings as the rollout evaluation),
under the safety filter in ``nominal`` or ``adaptive`` mode, or under none (``none``).
``--n-envs N`` runs N episodes at once. ``--vector native`` (the default where the scenario has a
native vector env) steps all N in one vector env under
:class:`~filters.SafetyFilterVectorWrapper` (one batched decision for all N), through
:class:`filters.rl.vec_env.VectorEnvAdapter` and SB3's ``VecMonitor``; ``--vector single`` builds
N single envs, each under :class:`~filters.SafetyFilterWrapper` and SB3's ``Monitor``, in a
``DummyVecEnv``. For the same seeds and actions the two run the same episodes
(``tests/test_sb3_vec_env.py``). TensorBoard logs (``DIR/tb``) carry SB3's return and length
plus ``safety/*``: cost, collisions (or crashes), and the fraction of filtered steps. Checkpoints
go to ``DIR/checkpoints``; the final agent to ``DIR/agent.zip``; a summary to ``DIR/summary.json``.

Both algorithms act in [−1, 1], rescaled onto the env's bounds above the filter
(:class:`filters.rl.agents.UnitBoxActions`), so that the filter judges the action in the env's units.
How the learner sees the filtered action: PPO learns from the policy's own sample; SAC stores
the action the filter applied (:class:`filters.rl.agents.FilteredSAC`).
``--intervention-penalty c`` subtracts c from the reward on every step the filter overrides,
which teaches the policy to stay away from the tube's boundary itself (off by default).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv, VectorWrapper
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnv

import safe_envs  # noqa: F401  (registers the scenarios)
from filters.cli import add_plugin_argument, load_plugins
from filters.guard.convention import check_threshold, safety_convention
from filters.guard.safety_filter import SafetyFilterWrapper
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.value_function import ValueFunction, load_value_function
from filters.rl.agents import (
    ALGORITHMS,
    FilteredSAC,
    UnitBoxActions,
    VectorUnitBoxActions,
    acts_in_unit_box,
    agent_policy,
    algorithm_class,
    load_agent,
    rescale_from_unit_box,
)
from filters.rl.vec_env import VectorEnvAdapter, step_info
from safe_envs.scenarios import get_scenario, scenario_names
from safe_envs.vector import ParamVectorEnv

__all__ = [
    "FilteredSAC",
    "SafetyEpisodeStats",
    "SafetyLogger",
    "VectorSafetyEpisodeStats",
    "acts_in_unit_box",
    "agent_policy",
    "algorithm_class",
    "load_agent",
    "make_env",
    "make_vector_env",
    "rescale_from_unit_box",
    "train",
]

FILTER_MODES = ("none", "nominal", "adaptive")
#: how the N training envs are stepped: one native vector env, or N single envs in a DummyVecEnv
VECTOR_MODES = ("native", "single")


class SafetyEpisodeStats(gym.Wrapper):
    """Accumulate an episode's safety figures and report them in the final step's ``info``.

    Also applies the optional intervention penalty to the reward the learner sees.
    """

    def __init__(
        self,
        env: gym.Env,
        failure_flag: str,
        intervention_penalty: float = 0.0,
        value_function: ValueFunction | None = None,
        success_flag: str = "goal_reached",
    ):
        super().__init__(env)
        self.failure_flag = failure_flag
        self.success_flag = success_flag
        self.intervention_penalty = float(intervention_penalty)
        self.value_function = value_function
        self._reset_stats()

    def _reset_stats(self) -> None:
        self.cost, self.failure, self.filtered, self.steps = 0.0, False, 0, 0
        self.started_safe: bool | None = None

    def reset(self, **kwargs):
        self._reset_stats()
        observation, info = self.env.reset(**kwargs)
        if self.value_function is not None:
            # does the safe set (the filter's default convention for this env, at the true β) hold the start?
            core = self.env.unwrapped
            convention = safety_convention(self.value_function, core)
            _, margin = convention.query(self.value_function, [core])
            self.started_safe = bool(convention.is_safe(margin[0]))
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self.cost += float(info.get("cost", 0.0))
        self.failure |= bool(info.get(self.failure_flag, False))
        active = bool(info.get("filter_active", False))
        self.filtered += int(active)
        if active:
            reward -= self.intervention_penalty
        if terminated or truncated:
            info["safety_episode"] = {
                "cost": self.cost,
                "failure": self.failure,
                "filtered_fraction": self.filtered / self.steps,
                "started_safe": self.started_safe,
                "success": bool(info.get(self.success_flag, False)),
            }
        return observation, reward, terminated, truncated, info


class VectorSafetyEpisodeStats(VectorWrapper):
    """:class:`SafetyEpisodeStats` for a vector env, in arrays: each sub-env's episode figures, and
    ``info["safety_episode"]`` (an object array masked to the sub-envs whose episode ended) with the
    same dict a single env's final step reports.

    The vector env must reset in the step that ends an episode (``SAME_STEP``) or be reset by the
    caller (``DISABLED``, ``reset(options={"reset_mask": ...})``), as :class:`VectorEnvAdapter`
    needs. Whether each episode started safe is one batched query over the sub-envs just reset.
    """

    def __init__(
        self,
        env: VectorEnv,
        failure_flag: str,
        intervention_penalty: float = 0.0,
        value_function: ValueFunction | None = None,
        success_flag: str = "goal_reached",
    ):
        super().__init__(env)
        mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        if mode == AutoresetMode.NEXT_STEP:
            raise ValueError(
                "VectorSafetyEpisodeStats needs a vector env with autoreset_mode 'SameStep' or 'Disabled', not NextStep"
            )
        self._same_step = mode == AutoresetMode.SAME_STEP
        self.failure_flag = failure_flag
        self.success_flag = success_flag
        self.intervention_penalty = float(intervention_penalty)
        self.value_function = value_function
        n = self.num_envs
        self.cost = np.zeros(n)
        self.failure = np.zeros(n, dtype=bool)
        self.filtered = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.started_safe = np.zeros(n, dtype=bool)

    def _start(self, rows: np.ndarray) -> None:
        """New episodes in ``rows``: clear their figures and ask whether the safe set holds each start."""
        self.cost[rows], self.failure[rows], self.filtered[rows], self.steps[rows] = 0.0, False, 0, 0
        vf = self.value_function
        if vf is None or not len(rows):
            return
        base = self.env.unwrapped
        if isinstance(base, ParamVectorEnv):
            # the filter's default convention for this env, at the true β, for all the rows in one query
            convention = safety_convention(vf, base.single_env)
            horizon = base.safety_horizon
            if isinstance(horizon, np.ndarray):
                horizon = horizon[rows]
            query = vf.with_options(clamp_params=True, outside_states="extrapolate")
            raw = query.value(base.safety_states(rows), base.betas[rows], horizon=horizon)
            self.started_safe[rows] = convention.is_safe(convention.margins(raw))
        elif isinstance(base, SyncVectorEnv):
            for row in rows:
                core = base.envs[row].unwrapped
                convention = safety_convention(vf, core)
                self.started_safe[row] = bool(convention.is_safe(convention.query(vf, [core])[1][0]))
        else:
            raise TypeError(
                f"VectorSafetyEpisodeStats reads the states of a native vector env or a SyncVectorEnv, got "
                f"{type(base).__name__}"
            )

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")  # read first: a SyncVectorEnv pops it
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        observations, infos = self.env.reset(seed=seed, options=options)
        self._start(rows)
        return observations, infos

    def _step_values(self, infos: dict[str, Any], key: str, fill: Any, dtype: type) -> np.ndarray:
        found = step_info(infos, key)
        if found is None:
            return np.full(self.num_envs, fill, dtype=dtype)
        values, mask = found
        return np.where(mask, values, fill).astype(dtype)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        observations, rewards, terminated, truncated, infos = self.env.step(actions)
        ended = np.logical_or(terminated, truncated)
        active = self._step_values(infos, "filter_active", False, bool)
        self.steps += 1
        self.cost += self._step_values(infos, "cost", 0.0, np.float64)
        self.failure |= self._step_values(infos, self.failure_flag, False, bool)
        self.filtered += active
        if self.intervention_penalty and active.any():
            rewards = rewards - self.intervention_penalty * active
        if ended.any():
            rows = np.flatnonzero(ended)
            success = self._step_values(infos, self.success_flag, False, bool)
            started = self.started_safe[rows].tolist() if self.value_function is not None else [None] * len(rows)
            figures = zip(
                rows.tolist(),
                self.cost[rows].tolist(),
                self.failure[rows].tolist(),
                (self.filtered[rows] / self.steps[rows]).tolist(),
                started,
                success[rows].tolist(),
                strict=True,
            )
            episodes = np.full(self.num_envs, None, dtype=object)
            for row, cost, failure, filtered_fraction, started_safe, succeeded in figures:
                episodes[row] = {
                    "cost": cost,
                    "failure": failure,
                    "filtered_fraction": filtered_fraction,
                    "started_safe": started_safe,
                    "success": succeeded,
                }
            infos["safety_episode"], infos["_safety_episode"] = episodes, ended.copy()
            if self._same_step:  # the rows already hold their next episodes
                self._start(rows)
        return observations, rewards, terminated, truncated, infos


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


class SafetyLogger(BaseCallback):
    """Log per-episode safety figures to TensorBoard and keep totals for the summary."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes = self.failures = self.successes = 0
        self.safe_starts = self.safe_start_failures = 0
        self.returns: list[float] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            stats = info.get("safety_episode")
            if stats is None:
                continue
            self.episodes += 1
            self.failures += int(stats["failure"])
            if stats["started_safe"]:
                self.safe_starts += 1
                self.safe_start_failures += int(stats["failure"])
            self.successes += int(stats["success"])
            self.returns.append(float(info["episode"]["r"]))
            self.logger.record_mean("safety/episode_cost", stats["cost"])
            self.logger.record_mean("safety/filtered_fraction", stats["filtered_fraction"])
            self.logger.record_mean("safety/failure_rate", float(stats["failure"]))
            self.logger.record("safety/failures_total", self.failures)
            self.logger.record("safety/episodes_total", self.episodes)
            self.logger.record("safety/failures_from_safe_starts", self.safe_start_failures)
        return True


class ProgressBar(BaseCallback):
    """A tqdm bar over the timesteps."""

    def __init__(self, timesteps: int, enabled: bool = True) -> None:
        super().__init__()
        self.timesteps, self.enabled = timesteps, enabled

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.timesteps, disable=not self.enabled, desc="timesteps", dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def _callbacks(out: Path, timesteps: int, checkpoint_every: int, progress: bool) -> tuple[SafetyLogger, CallbackList]:
    logger = SafetyLogger()
    checkpoints = CheckpointCallback(save_freq=max(1, checkpoint_every), save_path=str(out / "checkpoints"))
    return logger, CallbackList([logger, checkpoints, ProgressBar(timesteps, progress)])


def train(
    scenario: str,
    algo: str,
    filter_mode: str,
    timesteps: int,
    out: str | Path,
    n_envs: int = 4,
    seed: int = 0,
    intervention_penalty: float = 0.0,
    model: str | None = None,
    progress: bool = True,
    algo_kwargs: dict[str, Any] | None = None,
    threshold: float | None = None,
    vector: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train, save and summarise one agent; returns the summary (``algo_kwargs`` go to the SB3 class).

    ``vector``: ``"native"`` (one vector env, :func:`make_vector_env`; the default where the scenario
    has one) or ``"single"`` (N single envs, :func:`make_env`, in a ``DummyVecEnv``);
    ``env_kwargs`` override the scenario's env settings."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    spec = get_scenario(scenario)
    if filter_mode not in FILTER_MODES:
        raise ValueError(f"unknown filter {filter_mode!r}; expected one of {FILTER_MODES}")
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; expected one of {ALGORITHMS}")
    if not isinstance(timesteps, int) or timesteps < 1:
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    if not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    if not math.isfinite(float(intervention_penalty)):
        raise ValueError(f"intervention_penalty must be finite, got {intervention_penalty!r}")
    if threshold is not None:
        threshold = check_threshold(threshold)
    if vector is None:
        vector = "native" if spec.vector_entry_point is not None else "single"
    if vector not in VECTOR_MODES:
        raise ValueError(f"unknown vector mode {vector!r}; expected one of {VECTOR_MODES}")
    if vector == "native" and spec.vector_entry_point is None:
        raise ValueError(f"scenario {scenario!r} has no native vector env; train it with vector='single'")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    needs_model = filter_mode != "none" or spec.worst_case_opponent
    vf = load_value_function(model or scenario, expected_scenario=scenario) if needs_model else None
    if vector == "native":
        env = make_vector_env(
            scenario,
            filter_mode,
            vf,
            n_envs,
            intervention_penalty,
            threshold,
            normalize_actions=True,
            env_kwargs=env_kwargs,
        )
    else:
        env = DummyVecEnv(
            [
                lambda: make_env(
                    scenario,
                    filter_mode,
                    vf,
                    intervention_penalty,
                    threshold,
                    normalize_actions=True,
                    env_kwargs=env_kwargs,
                )
            ]
            * n_envs
        )
    env.seed(seed)
    cls = algorithm_class(algo)
    agent = cls("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **(algo_kwargs or {}))
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        print("tensorboard is not installed: logging to CSV only (pip install tensorboard)")
    agent.set_logger(configure(str(out / "tb"), formats))
    safety, callbacks = _callbacks(
        out, timesteps, checkpoint_every=max(1000, timesteps // 10) // n_envs, progress=progress
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    agent.learn(total_timesteps=timesteps, callback=callbacks)
    wall_clock, cpu_time = time.perf_counter() - start, time.process_time() - cpu_start
    agent.save(out / "agent.zip")
    summary = {
        "scenario": scenario,
        "algo": algo,
        "filter": filter_mode,
        "timesteps": int(agent.num_timesteps),
        "episodes": safety.episodes,
        "failures_during_training": safety.failures,
        "failure_kind": spec.failure_key,
        "safe_start_episodes": safety.safe_starts,
        "failures_from_safe_starts": safety.safe_start_failures,
        "successes_during_training": safety.successes,
        "mean_return_last_100": float(np.mean(safety.returns[-100:])) if safety.returns else float("nan"),
        "wall_clock_s": round(wall_clock, 1),
        "steps_per_second": round(agent.num_timesteps / wall_clock, 1),
        "cpu_time_s": round(cpu_time, 1),  # this process's CPU time in learn(), all threads
        "n_envs": n_envs,
        "vector": vector,
        "seed": seed,
        "intervention_penalty": intervention_penalty,
        "threshold": threshold,
        "value_function": None if vf is None else str(vf.directory),
        "normalized_actions": True,  # the agent acts in [−1, 1] (agent_policy rescales)
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    env.close()
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    load_plugins(argv)
    parser.add_argument("--scenario", default="air3d", choices=scenario_names())
    add_plugin_argument(parser)
    parser.add_argument("--algo", default="ppo", choices=ALGORITHMS)
    parser.add_argument("--filter", default="adaptive", choices=FILTER_MODES)
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--out", required=True)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument(
        "--vector",
        default=None,
        choices=VECTOR_MODES,
        help="native: one vector env under the batched filter (the default where the scenario has one); "
        "single: N single envs in a DummyVecEnv",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--intervention-penalty", type=float, default=0.0)
    parser.add_argument("--model", default=None, help="value-function folder (default: the shipped model)")
    parser.add_argument("--threshold", type=float, default=None, help="filter threshold (default: the model's)")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: SB3's small networks gain nothing from a pool that waits for its "
        "slowest thread, and lose most of their speed with it when another core is busy)",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be at least 1, got {args.threads}")
    if args.timesteps < 1:
        parser.error(f"--timesteps must be at least 1, got {args.timesteps}")
    if args.n_envs < 1:
        parser.error(f"--n-envs must be at least 1, got {args.n_envs}")
    if args.threshold is not None and not math.isfinite(args.threshold):
        parser.error(f"--threshold must be finite, got {args.threshold}")
    import torch

    torch.set_num_threads(args.threads)
    summary = train(
        args.scenario,
        args.algo,
        args.filter,
        args.timesteps,
        args.out,
        args.n_envs,
        args.seed,
        args.intervention_penalty,
        args.model,
        progress=not args.no_progress,
        threshold=args.threshold,
        vector=args.vector,
    )
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
