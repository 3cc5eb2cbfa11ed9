"""Rollout evaluation: no filter vs the nominal filter vs the adaptive filter.

    python -m filters.assurance.evaluate --scenario air3d --episodes 500 [--out results/air3d]

Every mode sees the same episodes (the same seeds: initial states and β schedules). Episodes run
in lockstep batches (:mod:`filters.assurance.rollouts`): one native vector env per batch, stepped
as arrays (``--engine vector``, the default where the scenario has one), or one env per episode
(``--engine single``), with the same episodes. Each step's filter decision for the whole batch is
one network query. Prints the table, writes ``episodes.csv``, ``summary.csv`` and
``summary.png`` under ``--out``. The scenario's env, task policy and failure/success keys come
from its registered :class:`safe_envs.ScenarioSpec`.

The batches (one filter mode, ``--batch-size`` seeds: by default 500 on the vector engine, where
a larger batch means fewer Python steps for the same episodes, and 100 on the single engine) are
the chunks of
:mod:`filters.assurance.backend`: they run in this process (``--backend serial``) or as Ray tasks
(``--backend ray``, on a local cluster or the one at ``--address``), with the same results.
"""

from __future__ import annotations

import argparse
import inspect
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments, using_backend
from filters.assurance.reporting import format_summary, write_outputs
from filters.assurance.rollouts import ENGINES, MODES, Policy, choose_engine, random_policy, run_batch
from filters.assurance.start_labels import region_certified_starts
from filters.assurance.statistics import EpisodeResult, summarize, wilson_interval
from filters.cli import add_plugin_argument, load_plugins
from filters.guard.convention import check_threshold
from filters.model.value_function import ValueFunction, load_value_function
from filters.rl.agents import agent_policy
from safe_envs.deprecation import renamed_keywords
from safe_envs.scenarios import get_scenario, scenario_names

__all__ = ["MODES", "EpisodeResult", "evaluate", "format_summary", "summarize", "wilson_interval"]


@dataclass(frozen=True)
class _EpisodeJob:
    """What every batch of an evaluation shares (the scenario by name: a worker looks it up)."""

    scenario: str
    threshold: float | None
    policy: Policy | None
    env_overrides: dict[str, Any] | None
    filter_kwargs: dict[str, Any] | None
    engine: str | None = None


#: episodes per lockstep batch by engine: the vector engine's step costs little more for more rows
DEFAULT_BATCH_SIZE = {"vector": 500, "single": 100}


def _episode_batch(vf: ValueFunction, job: _EpisodeJob, chunk: tuple[str, list[int]]) -> list[EpisodeResult]:
    """One batch: the episodes ``seeds`` under filter ``mode``. A policy that draws at random
    (:class:`~filters.assurance.rollouts.RandomPolicy`) is keyed by the batch's seeds."""
    mode, seeds = chunk
    policy = job.policy
    if policy is not None and hasattr(policy, "for_chunk"):
        policy = policy.for_chunk(seeds)
    spec = get_scenario(job.scenario)
    return run_batch(
        spec, vf, mode, seeds, job.threshold, policy, job.env_overrides, job.filter_kwargs, engine=job.engine
    )


def _threshold_from_filter_kwargs(
    threshold: float | None, filter_kwargs: dict[str, Any] | None
) -> tuple[float | None, dict[str, Any] | None]:
    """``filter_kwargs["threshold"]`` as the ``threshold`` argument (the filter takes it once), or
    a ValueError where the two disagree."""
    if not filter_kwargs or "threshold" not in filter_kwargs:
        return threshold, filter_kwargs
    rest = {key: value for key, value in filter_kwargs.items() if key != "threshold"}
    given = filter_kwargs["threshold"]
    if threshold is not None and given != threshold:
        raise ValueError(f"threshold={threshold!r} and filter_kwargs['threshold']={given!r} disagree: give one")
    return given, rest


@renamed_keywords(vf="value_function")
def evaluate(
    scenario: str,
    episodes: int,
    value_function: ValueFunction | None = None,
    seed: int = 0,
    batch_size: int | None = None,
    threshold: float | None = None,
    modes: tuple[str, ...] = MODES,
    progress: bool = True,
    policy: Policy | None = None,
    env_overrides: dict[str, Any] | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    *,
    backend: str | Backend | None = None,
    address: str | None = None,
    engine: str | None = None,
) -> tuple[dict[str, dict[str, float]], list[EpisodeResult]]:
    """Summaries per mode and all episode results (``policy``: e.g. a trained agent's;
    ``env_overrides``: env kwargs that replace the scenario's, e.g. ``max_time``;
    ``filter_kwargs``: :class:`~filters.guard.safety_filter.SafetyFilter` options, e.g. ``method``).

    The batches of ``batch_size`` episodes per mode (None: :data:`DEFAULT_BATCH_SIZE` of the
    engine; the episodes do not depend on it) run on ``backend`` (with ``address``, see
    :mod:`filters.assurance.backend`); the results come back in order, and the summaries are
    computed from all of them here. ``engine``: ``"vector"`` (one native vector env per batch, the
    default where the scenario has one) or ``"single"`` (one env per episode); both give the same
    episodes (:mod:`filters.assurance.rollouts`)."""
    spec = get_scenario(scenario)  # an unknown scenario fails here, before anything runs
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"batch_size must be a positive integer or None, got {batch_size!r}")
    threshold, filter_kwargs = _threshold_from_filter_kwargs(threshold, filter_kwargs)
    if threshold is not None:
        threshold = check_threshold(threshold)
    unknown = set(modes) - set(MODES)
    if unknown or not modes:
        raise ValueError(f"modes must be a non-empty subset of {MODES}, got {modes!r}")
    engine = choose_engine(spec, policy, engine)  # an engine the scenario lacks fails here too
    batch_size = batch_size or DEFAULT_BATCH_SIZE[engine]
    value_function = value_function or load_value_function(scenario)
    seeds = [seed + i for i in range(episodes)]
    chunks = [(mode, seeds[start : start + batch_size]) for mode in modes for start in range(0, episodes, batch_size)]
    job = _EpisodeJob(scenario, threshold, policy, env_overrides, filter_kwargs, engine)
    with using_backend(backend, address) as runner:
        parts = runner.map(
            _episode_batch,
            value_function,
            job,
            chunks,
            sizes=[len(batch) for _, batch in chunks],
            desc=f"{scenario} rollouts" if progress else None,
            unit="ep",
        )
    if threshold is None:  # the default labels: a start certified by the box or the env-starts certificate
        _label_region_certified_starts(value_function, scenario, seeds, env_overrides, parts)
    everything: list[EpisodeResult] = []
    summaries = {}
    for mode in modes:
        results = [
            result for (chunk_mode, _), part in zip(chunks, parts, strict=True) if chunk_mode == mode for result in part
        ]
        summaries[mode] = summarize(results)
        everything += results
    return summaries, everything


def _label_region_certified_starts(
    vf: ValueFunction,
    scenario: str,
    seeds: list[int],
    env_overrides: dict[str, Any] | None,
    parts: list[list[EpisodeResult]],
) -> None:
    """Mark the episodes whose start the model's certificate over the env's starts covers as safe
    starts too (:mod:`filters.assurance.start_labels`), in every mode alike."""
    certified = region_certified_starts(vf, scenario, seeds, env_overrides)
    if certified is None:
        return
    by_seed = dict(zip(seeds, certified.tolist(), strict=True))
    for part in parts:
        for result in part:
            result.started_safe = result.started_safe or by_seed[result.seed]


def env_takes_walker(scenario: str) -> bool:
    """Whether the scenario's env takes ``walker=`` (how a human walks) rather than a pursuer."""
    entry_point = gym.spec(get_scenario(scenario).env_id).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    return "walker" in inspect.signature(creator).parameters


def _parser() -> argparse.ArgumentParser:
    """The command's arguments (after :func:`~filters.cli.load_plugins`: ``--scenario`` offers the
    plugins' scenarios too)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d", choices=scenario_names())
    add_plugin_argument(parser)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--model", default=None, help=MODEL_HELP)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="episodes per lockstep batch (default: 500 on the vector engine, 100 on the single one)",
    )
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--agent", default=None, help="a saved SB3 agent (zip) to evaluate instead of the task policy")
    parser.add_argument(
        "--policy", choices=["task", "random"], default="task", help="the scenario's task policy, or random actions"
    )
    parser.add_argument(
        "--method", choices=["gradient", "lookahead"], default=None, help="the filter's action (default: the filter's)"
    )
    parser.add_argument(
        "--pursuer",
        default=None,
        help="the envs' pursuer instead of the scenario's (the games: air3d, three_vehicle); for an env whose "
        "human walks (human_robot) a deprecated name of --walker, for one release",
    )
    parser.add_argument(
        "--walker", default=None, help="how the human walks instead of the scenario's (human_robot: arc_pursuit)"
    )
    parser.add_argument("--max-time", type=float, default=None, help="episode length (s) instead of the scenario's")
    parser.add_argument("--beta-schedule", default=None, help="the envs' beta_schedule instead of the scenario's")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=None,
        help="vector: one native vector env per batch (the default where the scenario has one); "
        "single: one env per episode",
    )
    parser.add_argument("--out", default=None)
    add_backend_arguments(parser)
    return parser


def _checked_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    """The env overrides the parsed arguments name, after a parser error for a bad number or a
    walker the env lacks; ``--pursuer`` for an env whose human walks is ``--walker``, with a
    DeprecationWarning that points at :func:`main`'s caller."""
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.batch_size is not None and args.batch_size < 1:
        parser.error(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.threshold is not None and not math.isfinite(args.threshold):
        parser.error(f"--threshold must be finite, got {args.threshold}")
    overrides: dict[str, Any] = {}
    if args.beta_schedule is not None:
        overrides["beta_schedule"] = args.beta_schedule
    if args.max_time is not None:
        if not (math.isfinite(args.max_time) and args.max_time > 0):
            parser.error("--max-time must be positive")
        overrides["max_time"] = args.max_time
    pursuer, walker = args.pursuer, args.walker
    takes_walker = env_takes_walker(args.scenario)
    if walker is not None and not takes_walker:
        parser.error(f"--walker is for an env whose human walks (human_robot); {args.scenario}'s env takes none")
    if pursuer is not None and takes_walker:  # the deprecated name of --walker there
        if walker is not None:
            parser.error("pass --walker only (--pursuer is its deprecated name for this env)")
        warnings.warn(
            f"--pursuer for {args.scenario} is deprecated: pass --walker {pursuer} (how the human walks)",
            DeprecationWarning,
            stacklevel=3,
        )
        pursuer, walker = None, pursuer
    if pursuer is not None:
        overrides["pursuer"] = pursuer
    if walker is not None:
        overrides["walker"] = walker
    return overrides


def _run(
    args: argparse.Namespace, vf: ValueFunction, policy: Policy | None, overrides: dict[str, Any], backend: Backend
) -> tuple[dict[str, dict[str, float]], list[EpisodeResult]]:
    """The evaluation the arguments describe, on ``backend`` (closed after it)."""
    with backend:
        return evaluate(
            args.scenario,
            args.episodes,
            vf,
            args.seed,
            args.batch_size,
            args.threshold,
            policy=policy,
            env_overrides=overrides,
            filter_kwargs=None if args.method is None else {"method": args.method},
            backend=backend,
            engine=args.engine,
        )


def _report(
    args: argparse.Namespace, summaries: dict[str, dict[str, float]], results: list[EpisodeResult], start: float
) -> None:
    """Print the table, write the CSV files and the plot under ``--out``, and say where and how
    long it took since ``start`` (``time.perf_counter``)."""
    print(format_summary(args.scenario, summaries))
    out = Path(args.out or f"results/{args.scenario}")
    write_outputs(out, args.scenario, summaries, results)
    print(
        f"{args.episodes} episodes x {len(summaries)} modes in {time.perf_counter() - start:.0f} s; "
        f"CSV and plot in {out}/"
    )


def main(argv: list[str] | None = None) -> None:
    plugins = load_plugins(argv)
    parser = _parser()
    args = parser.parse_args(argv)
    overrides = _checked_arguments(parser, args)
    backend = backend_from_arguments(parser, args, plugins)
    vf = model_from_arguments(parser, args.scenario, args.model)
    policy = agent_policy(args.agent) if args.agent else (random_policy(args.seed) if args.policy == "random" else None)
    start = time.perf_counter()
    summaries, results = _run(args, vf, policy, overrides, backend)
    _report(args, summaries, results, start)


if __name__ == "__main__":
    main()
