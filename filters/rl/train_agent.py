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

This module holds :func:`train` and the command line; the envs come from
:mod:`filters.rl.env_factories`, the callbacks from :mod:`filters.rl.callbacks`.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

import safe_envs  # noqa: F401  (registers the scenarios)
from filters.cli import add_plugin_argument, load_plugins
from filters.guard.convention import check_threshold
from filters.model.value_function import ValueFunction, load_value_function
from filters.rl import agents, env_factories
from filters.rl.callbacks import training_callbacks
from safe_envs.scenarios import ScenarioSpec, get_scenario, scenario_names

if TYPE_CHECKING:  # not imported at run time, so that the old name warns (MOVED_NAMES)
    from filters.rl.callbacks import SafetyLogger

__all__ = ["main", "train"]

FILTER_MODES = ("none", "nominal", "adaptive")
#: how the N training envs are stepped: one native vector env, or N single envs in a DummyVecEnv
VECTOR_MODES = ("native", "single")

#: names this module no longer defines or re-exports → the module that defines them (they go in 0.3)
MOVED_NAMES: dict[str, str] = {
    **dict.fromkeys(
        (
            "ALGORITHMS",
            "FilteredSAC",
            "UnitBoxActions",
            "VectorUnitBoxActions",
            "acts_in_unit_box",
            "agent_policy",
            "algorithm_class",
            "load_agent",
            "rescale_from_unit_box",
        ),
        "filters.rl.agents",
    ),
    "SafetyEpisodeStats": "filters.rl.episode_statistics",
    "VectorSafetyEpisodeStats": "filters.rl.episode_statistics",
    "make_env": "filters.rl.env_factories",
    "make_vector_env": "filters.rl.env_factories",
    "SafetyLogger": "filters.rl.callbacks",
    "ProgressBar": "filters.rl.callbacks",
}


def __getattr__(name: str) -> Any:
    """The names that moved out (:data:`MOVED_NAMES`), from their home, with a DeprecationWarning."""
    home = MOVED_NAMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(
        f"{__name__}.{name} is now {home}.{name}; import it from there (the old name goes in 0.3)",
        DeprecationWarning,
        stacklevel=2,
    )
    return getattr(importlib.import_module(home), name)


def _checked_settings(
    spec: ScenarioSpec,
    scenario: str,
    algo: str,
    filter_mode: str,
    timesteps: int,
    n_envs: int,
    intervention_penalty: float,
    threshold: float | None,
    vector: str | None,
) -> tuple[float | None, str]:
    """Refuse bad settings of :func:`train` by name; returns the checked threshold and the vector
    mode (``vector=None``: native where the scenario has a native vector env, else single)."""
    if filter_mode not in FILTER_MODES:
        raise ValueError(f"unknown filter {filter_mode!r}; expected one of {FILTER_MODES}")
    if algo not in agents.ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; expected one of {agents.ALGORITHMS}")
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
    return threshold, vector


def _training_envs(
    scenario: str,
    filter_mode: str,
    vf: ValueFunction | None,
    n_envs: int,
    intervention_penalty: float,
    threshold: float | None,
    vector: str,
    env_kwargs: dict[str, Any] | None,
) -> VecEnv:
    """The N envs SB3 trains in, actions in [−1, 1]: one native vector env (``vector="native"``)
    or N single envs in a ``DummyVecEnv`` (``"single"``)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    if vector == "native":
        return env_factories.make_vector_env(
            scenario,
            filter_mode,
            vf,
            n_envs,
            intervention_penalty,
            threshold,
            normalize_actions=True,
            env_kwargs=env_kwargs,
        )
    return DummyVecEnv(
        [
            lambda: env_factories.make_env(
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


def _training_logger(out: Path) -> Any:
    """SB3's logger into ``out/tb``: CSV, and TensorBoard where it is installed."""
    from stable_baselines3.common.logger import configure

    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        print("tensorboard is not installed: logging to CSV only (pip install tensorboard)")
    return configure(str(out / "tb"), formats)


def _summary(
    *,
    scenario: str,
    algo: str,
    filter_mode: str,
    failure_kind: str,
    agent: Any,
    safety: SafetyLogger,
    wall_clock: float,
    cpu_time: float,
    n_envs: int,
    vector: str,
    seed: int,
    intervention_penalty: float,
    threshold: float | None,
    vf: ValueFunction | None,
) -> dict[str, Any]:
    """What ``summary.json`` holds: the run's settings, its episodes' safety totals and its speed."""
    return {
        "scenario": scenario,
        "algo": algo,
        "filter": filter_mode,
        "timesteps": int(agent.num_timesteps),
        "episodes": safety.episodes,
        "failures_during_training": safety.failures,
        "failure_kind": failure_kind,
        "safe_start_episodes": safety.safe_starts,
        "failures_from_safe_starts": safety.safe_start_failures,
        # the safe starts that no β change put inside the new tube (None: not followed, e.g. no model)
        "recoverable_safe_starts": safety.recoverable_starts if vf is not None else None,
        "failures_from_recoverable_starts": safety.recoverable_failures if vf is not None else None,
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

    ``vector``: ``"native"`` (one vector env, :func:`~filters.rl.env_factories.make_vector_env`; the
    default where the scenario has one) or ``"single"`` (N single envs,
    :func:`~filters.rl.env_factories.make_env`, in a ``DummyVecEnv``); ``env_kwargs`` override the
    scenario's env settings. ``model`` (a folder or a shipped model's name) is loaded in every mode,
    so that under ``"none"`` too the episodes that start safe are counted; without it an unfiltered
    run loads a model only where the scenario's opponent needs one."""
    spec = get_scenario(scenario)
    threshold, vector = _checked_settings(
        spec, scenario, algo, filter_mode, timesteps, n_envs, intervention_penalty, threshold, vector
    )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # a model named explicitly is loaded under no filter too: the safe starts of an unfiltered run are counted
    needs_model = filter_mode != "none" or spec.worst_case_opponent or model is not None
    vf = load_value_function(model or scenario, expected_scenario=scenario) if needs_model else None
    env = _training_envs(scenario, filter_mode, vf, n_envs, intervention_penalty, threshold, vector, env_kwargs)
    env.seed(seed)
    cls = agents.algorithm_class(algo)
    agent = cls("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **(algo_kwargs or {}))
    agent.set_logger(_training_logger(out))
    safety, callbacks = training_callbacks(
        out, timesteps, checkpoint_every=max(1000, timesteps // 10) // n_envs, progress=progress
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    agent.learn(total_timesteps=timesteps, callback=callbacks)
    wall_clock, cpu_time = time.perf_counter() - start, time.process_time() - cpu_start
    agent.save(out / "agent.zip")
    summary = _summary(
        scenario=scenario,
        algo=algo,
        filter_mode=filter_mode,
        failure_kind=spec.failure_key,
        agent=agent,
        safety=safety,
        wall_clock=wall_clock,
        cpu_time=cpu_time,
        n_envs=n_envs,
        vector=vector,
        seed=seed,
        intervention_penalty=intervention_penalty,
        threshold=threshold,
        vf=vf,
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    env.close()
    return summary


def main(argv: list[str] | None = None) -> None:
    """The command line: check the flags, set torch's threads, train, print the summary."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    load_plugins(argv)
    parser.add_argument("--scenario", default="air3d", choices=scenario_names())
    add_plugin_argument(parser)
    parser.add_argument("--algo", default="ppo", choices=agents.ALGORITHMS)
    parser.add_argument("--filter", default="adaptive", choices=FILTER_MODES)
    parser.add_argument(
        "--timesteps",
        type=int,
        default=100_000,
        help="env steps to train at least: SB3 stops only at the end of a rollout, so PPO trains a whole"
        " multiple of n_steps x --n-envs (2,048 x 4 by default: --timesteps 4096 trains 8,192)",
    )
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
