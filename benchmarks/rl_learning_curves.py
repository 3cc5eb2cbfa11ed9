"""Learning curves of PPO and SAC under no filter, the nominal and the adaptive filter (issue #48).

    python benchmarks/rl_learning_curves.py [--seeds 3] [--ppo-timesteps 32768] [--sac-timesteps 12288]
        [--episodes 60] [--out runs/rl_learning_curves] [--figures docs/reports/figures]
        [--version v0] [--scenarios air3d ...] [--algos ppo sac] [--modes none nominal adaptive]
    python benchmarks/rl_learning_curves.py --report-only   # tables and figures from the finished runs

Each run is one :func:`filters.rl.train_agent.train` call on the scenario's native vector env
(``--n-envs`` 16 for PPO; for SAC ``--sac-n-envs``, else :data:`SAC_N_ENVS`: SAC takes one gradient
step per vector step, and Air3D's meets its return target in 12,288 steps only with one update per
2 env steps; actions in [−1, 1]), with the shipped model loaded in every mode, so that the episodes
that start safe are counted under no filter too. PPO runs
on all four scenarios, SAC on Air3D and the rocket (continuous actions, short episodes). Every run
writes SB3's TensorBoard and CSV logs to ``OUT/<run>/tb``; its learning curve is read back from that
CSV (``progress.csv``): the mean return of the last ``--window`` episodes (SB3's
``rollout/ep_rew_mean``), the mean cost of the episodes that ended since the previous log line
(``safety/episode_cost``: 1 per failure step, as the env's ``info["cost"]`` reports it) and the
running count of failures from safe starts, against env steps. The finished agent is then evaluated
with :func:`filters.assurance.evaluate.evaluate` on ``--episodes`` episodes per mode (seed 10,000 +
the run's seed, the same episodes for every agent of that seed): under the filter it trained with
and unfiltered, and the unfiltered agent under all three modes. One JSON per finished run
(``OUT/results/<run>.json``) holds its summary, curve and evaluation; a rerun skips those runs, so
the benchmark resumes where it stopped. The tables (Markdown) and the figures (one PNG per scenario
and algorithm: return, cost and failures from safe starts against steps, the mean over seeds and
their range) come from those JSONs.

The training table also counts the safe starts that stayed *recoverable* (no β change put the state
inside the new tube, the evaluation's notion; :mod:`filters.rl.episode_statistics`) and their
failures: a failure from a safe start that was not recoverable is no filter's to prevent.
``--version v1`` trains and evaluates on the ``-v1`` ids' defaults
(:meth:`safe_envs.ScenarioSpec.version_overrides`; run names end in ``_v1``); ``--scenarios``,
``--algos`` and ``--modes`` run part of the plan.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):  # run as a file: the repository root holds the packages
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from filters.assurance.evaluate import MODES, evaluate  # noqa: E402
from filters.assurance.statistics import wilson_interval  # noqa: E402
from filters.model.value_function import load_value_function  # noqa: E402
from filters.rl.agents import agent_policy  # noqa: E402
from filters.rl.train_agent import train  # noqa: E402
from safe_envs import get_scenario  # noqa: E402

PPO_SCENARIOS = ("air3d", "rocket_landing", "human_robot", "three_vehicle")
SAC_SCENARIOS = ("air3d", "rocket_landing")
#: SAC's envs per scenario unless ``--sac-n-envs`` is given (one gradient step per vector step)
SAC_N_ENVS = {"air3d": 2, "rocket_landing": 8}
#: the curve's columns in SB3's progress.csv → the names a result's curve carries
CURVE_COLUMNS = {
    "time/total_timesteps": "steps",
    "rollout/ep_rew_mean": "return",
    "safety/episode_cost": "cost",
    "safety/failure_rate": "failure_rate",
    "safety/episodes_total": "episodes",
    "safety/failures_from_safe_starts": "safe_start_failures",
}


@dataclass(frozen=True)
class Run:
    """One training run: a scenario, an algorithm, the filter it trains under and a seed."""

    scenario: str
    algo: str
    mode: str
    seed: int
    version: str = "v0"
    #: subtracted from the learner's reward on every step the filter overrides (0: none)
    intervention_penalty: float = 0.0

    @property
    def name(self) -> str:
        """The run's folder and result name, e.g. ``air3d_ppo_adaptive_s0`` (``…_s0_v1`` on ``-v1``,
        ``…_penalty0.05`` with an intervention penalty)."""
        suffix = "" if self.version == "v0" else f"_{self.version}"
        if self.intervention_penalty:
            suffix += f"_penalty{self.intervention_penalty:g}"
        return f"{self.scenario}_{self.algo}_{self.mode}_s{self.seed}{suffix}"

    def env_overrides(self) -> dict[str, Any]:
        """The env settings of the run's version (none for ``v0``, the scenario's env as it is)."""
        spec = get_scenario(self.scenario)
        return spec.version_overrides(spec.version_id(self.version))


def plan(
    seeds: int,
    ppo: tuple[str, ...] = PPO_SCENARIOS,
    sac: tuple[str, ...] = SAC_SCENARIOS,
    modes: tuple[str, ...] = MODES,
    version: str = "v0",
    intervention_penalty: float = 0.0,
) -> list[Run]:
    """All runs: PPO's seed by seed, then SAC's (the costlier per step) seed by seed; a run cut
    short leaves whole seeds of every PPO setting behind it first."""
    return [
        Run(scenario, algo, mode, seed, version, intervention_penalty if mode != "none" else 0.0)
        for algo, scenarios in (("ppo", ppo), ("sac", sac))
        for seed in range(seeds)
        for scenario in scenarios
        for mode in MODES
        if mode in modes
    ]


def algo_settings(algo: str, window: int) -> dict[str, Any]:
    """SB3 settings of each algorithm: PPO rollouts of 128 steps per env (2,048 with 16 envs), so that
    the curve has a point every 2,048 steps; SAC's defaults but 1,000 random steps first."""
    if algo == "ppo":
        return {"n_steps": 128, "batch_size": 256, "stats_window_size": window}
    return {"learning_starts": 1000, "stats_window_size": window}


def evaluation_modes(training_mode: str) -> tuple[str, ...]:
    """Where an agent is evaluated: unfiltered and under its own filter; the unfiltered agent
    under all three modes (what a filtered agent's return is compared with)."""
    return MODES if training_mode == "none" else ("none", training_mode)


def read_curve(progress_csv: Path) -> dict[str, list[float]]:
    """The learning curve in SB3's CSV log: one list per :data:`CURVE_COLUMNS` name, NaN where a
    log line lacks the value (no episode ended since the last line)."""
    curve: dict[str, list[float]] = {name: [] for name in CURVE_COLUMNS.values()}
    if not progress_csv.exists():
        return curve
    with progress_csv.open(newline="") as handle:
        for row in csv.DictReader(handle):
            for column, name in CURVE_COLUMNS.items():
                value = row.get(column, "")
                curve[name].append(float(value) if value not in ("", None) else math.nan)
    return curve


def result_path(out: Path, run: Run) -> Path:
    """Where a finished run's result lies: its presence is what a rerun skips on."""
    return out / "results" / f"{run.name}.json"


def run_one(run: Run, timesteps: int, out: Path, episodes: int, n_envs: int, window: int) -> dict[str, Any]:
    """Train, read the curve, evaluate; write and return the run's result. A run whose result
    exists is not run again: its JSON is returned as it is."""
    path = result_path(out, run)
    if path.exists():
        return json.loads(path.read_text())
    folder = out / run.name
    cpu_start = time.process_time()
    overrides = run.env_overrides()
    summary = train(
        run.scenario,
        run.algo,
        run.mode,
        timesteps,
        folder,
        n_envs=n_envs,
        seed=run.seed,
        intervention_penalty=run.intervention_penalty,
        model=run.scenario,
        progress=False,
        algo_kwargs=algo_settings(run.algo, window),
        vector="native",
        env_kwargs=overrides or None,
    )
    shutil.rmtree(folder / "checkpoints", ignore_errors=True)  # the final agent.zip is kept
    summaries, _ = evaluate(
        run.scenario,
        episodes,
        load_value_function(run.scenario),
        seed=10_000 + run.seed,
        modes=evaluation_modes(run.mode),
        progress=False,
        policy=agent_policy(folder),
        env_overrides=overrides or None,
    )
    result = {
        "run": run.__dict__,
        "summary": summary,
        "curve": read_curve(folder / "tb" / "progress.csv"),
        "evaluation": summaries,
        "window": window,
        "cpu_s": round(time.process_time() - cpu_start, 1),  # training and evaluation, this process
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    partial.write_text(json.dumps(result, indent=1) + "\n")
    partial.replace(path)  # a run killed while writing leaves no result behind
    return result


def load_results(out: Path) -> list[dict[str, Any]]:
    """Every finished run's result under ``out/results``."""
    return [json.loads(p.read_text()) for p in sorted((out / "results").glob("*.json"))]


def aggregate(curves: list[dict[str, list[float]]], key: str, points: int = 40) -> dict[str, np.ndarray]:
    """Mean, lowest and highest of ``key`` over seeds on one grid of steps: each seed's curve
    (NaN-free points) is interpolated onto the steps that every seed covers."""
    tracks = []
    for curve in curves:
        steps, values = np.asarray(curve["steps"], float), np.asarray(curve[key], float)
        keep = np.isfinite(steps) & np.isfinite(values)
        if keep.sum() >= 2:
            tracks.append((steps[keep], values[keep]))
    if not tracks:
        empty = np.array([])
        return {"steps": empty, "mean": empty, "low": empty, "high": empty, "seeds": 0}
    start, stop = max(t[0][0] for t in tracks), min(t[0][-1] for t in tracks)
    grid = np.linspace(start, stop, points) if stop > start else np.array([stop])
    stacked = np.stack([np.interp(grid, s, v) for s, v in tracks])
    return {
        "steps": grid,
        "mean": stacked.mean(axis=0),
        "low": stacked.min(axis=0),
        "high": stacked.max(axis=0),
        "seeds": len(tracks),
    }


def label(run: dict[str, Any]) -> str:
    """A result's scenario as the tables name it: ``air3d``, ``air3d (-v1)`` off ``v0``, and with an
    intervention penalty ``air3d (-v1, penalty 0.05)``."""
    notes = [] if run.get("version", "v0") == "v0" else [f"-{run['version']}"]
    if run.get("intervention_penalty"):
        notes.append(f"penalty {run['intervention_penalty']:g}")
    return run["scenario"] if not notes else f"{run['scenario']} ({', '.join(notes)})"


def group(results: list[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """Results by (scenario and version, algorithm, training mode), in seed order."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    order = {scenario: index for index, scenario in enumerate(PPO_SCENARIOS)}

    def key(result: dict[str, Any]) -> tuple[Any, ...]:
        run = result["run"]
        return (
            order.get(run["scenario"], len(order)),
            run.get("version", "v0"),
            run["scenario"],
            run["algo"],
            MODES.index(run["mode"]),
            run["seed"],
        )

    for result in sorted(results, key=key):
        run = result["run"]
        groups.setdefault((label(run), run["algo"], run["mode"]), []).append(result)
    return groups


def _count(successes: int, total: int) -> str:
    """``k of n (p %, low–high)`` with the Wilson 95 % interval."""
    if total == 0:
        return "0 of 0"
    low, high = wilson_interval(successes, total)
    return f"{successes} of {total} ({100 * successes / total:.1f} %, {100 * low:.1f}–{100 * high:.1f})"


def _pooled(results: list[dict[str, Any]], mode: str, rate: str, count: str) -> tuple[int, int]:
    """Events and episodes over seeds of one evaluation mode: ``rate`` × ``count`` per seed."""
    events = total = 0
    for result in results:
        s = result["evaluation"][mode]
        events += round(s[rate] * s[count])
        total += int(s[count])
    return events, total


def _returns(results: list[dict[str, Any]], mode: str) -> str:
    """Mean evaluation return over seeds, with the seeds' lowest and highest."""
    values = [r["evaluation"][mode]["mean_return"] for r in results if mode in r["evaluation"]]
    if not values:
        return "–"
    return f"{np.mean(values):.2f} ({min(values):.2f} to {max(values):.2f})"


def _recoverable(runs: list[dict[str, Any]]) -> str:
    """Failures from the safe starts that stayed recoverable, pooled over seeds; a dash where a run
    did not count them (a result written before the count existed)."""
    summaries = [r["summary"] for r in runs]
    if any(s.get("recoverable_safe_starts") is None for s in summaries):
        return "–"
    failures = sum(s["failures_from_recoverable_starts"] for s in summaries)
    return _count(failures, sum(s["recoverable_safe_starts"] for s in summaries))


def training_table(results: list[dict[str, Any]]) -> list[str]:
    """Training: failures from safe starts (all of them, and those that stayed recoverable) and task
    success over all training episodes, one line per scenario, algorithm and training mode, pooled
    over seeds (Wilson 95 % intervals)."""
    lines = [
        "| scenario | algo | trained with | seeds | training episodes | failures from safe starts "
        "| from recoverable safe starts | task success |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (scenario, algo, mode), runs in group(results).items():
        safe = sum(r["summary"]["safe_start_episodes"] for r in runs)
        safe_failures = sum(r["summary"]["failures_from_safe_starts"] for r in runs)
        successes = sum(r["summary"]["successes_during_training"] for r in runs)
        episodes = sum(r["summary"]["episodes"] for r in runs)
        lines.append(
            f"| {scenario} | {algo.upper()} | {mode} | {len(runs)} | {episodes} | {_count(safe_failures, safe)} "
            f"| {_recoverable(runs)} | {_count(successes, episodes)} |"
        )
    return lines


def evaluation_table(results: list[dict[str, Any]]) -> list[str]:
    """The final evaluation: each agent under the filter it trained with (return, success, failures
    from safe starts) beside the unfiltered agent under that filter, and each agent unfiltered;
    returns are the mean over seeds (lowest to highest seed), counts pooled over seeds."""
    lines = [
        "| scenario | algo | trained with | return under its filter | unfiltered agent under that filter "
        "| success under its filter | failures from safe starts under its filter | return unfiltered "
        "| success unfiltered |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    groups = group(results)
    for (scenario, algo, mode), runs in groups.items():
        unpenalised = label({**runs[0]["run"], "intervention_penalty": 0.0})  # the unfiltered agent has none
        baseline = groups.get((unpenalised, algo, "none"), [])
        own_success = _pooled(runs, mode, "success_rate", "episodes")
        own_safe = _pooled(runs, mode, "safe_start_failure_rate", "safe_start_episodes")
        none_success = _pooled(runs, "none", "success_rate", "episodes")
        lines.append(
            f"| {scenario} | {algo.upper()} | {mode} | {_returns(runs, mode)} | {_returns(baseline, mode)} "
            f"| {_count(*own_success)} | {_count(*own_safe)} | {_returns(runs, 'none')} | {_count(*none_success)} |"
        )
    return lines


def plot(results: list[dict[str, Any]], figures: Path) -> list[Path]:
    """One PNG per scenario (and version) and algorithm: return and cost per episode and the running
    count of failures from safe starts against env steps, one line per training mode and
    intervention penalty (the mean over seeds, shaded between the lowest and highest seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    colours = {"none": "tab:grey", "nominal": "tab:red", "adaptive": "tab:blue"}
    figures_of: dict[tuple[str, str], list[tuple[str, list[dict[str, Any]]]]] = {}
    for (_, algo, mode), runs in group(results).items():
        penalty = runs[0]["run"].get("intervention_penalty") or 0.0
        scenario = label({**runs[0]["run"], "intervention_penalty": 0.0})
        line = mode if not penalty else f"{mode}, penalty {penalty:g}"
        figures_of.setdefault((scenario, algo), []).append((line, runs))
    written = []
    for (scenario, algo), lines in sorted(figures_of.items()):
        fig, axes = plt.subplots(1, 3, figsize=(11, 3), dpi=80)
        for line, runs in lines:
            colour = colours[runs[0]["run"]["mode"]]
            style = "--" if runs[0]["run"].get("intervention_penalty") else "-"
            for axis, key in zip(axes, ("return", "cost", "safe_start_failures"), strict=True):
                agg = aggregate([r["curve"] for r in runs], key)
                if not agg["seeds"]:
                    continue
                axis.plot(agg["steps"], agg["mean"], style, color=colour, label=f"{line} ({agg['seeds']} seeds)")
                axis.fill_between(agg["steps"], agg["low"], agg["high"], color=colour, alpha=0.2, lw=0)
        window = lines[0][1][0]["window"]
        axes[0].set_ylabel(f"return (mean of last {window} episodes)", fontsize=8)
        failure = get_scenario(scenario.split(" ")[0]).failure_key
        axes[1].set_ylabel(f"cost per episode ({failure})", fontsize=8)
        axes[2].set_ylabel(f"{failure}s from safe starts so far", fontsize=8)
        for axis in axes:
            axis.set_xlabel("env steps")
            axis.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
            axis.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.suptitle(f"{algo.upper()} on {scenario}", fontsize=10)
        fig.tight_layout()
        stem = scenario.replace(" (-", "_").replace(")", "")  # air3d (-v1) → air3d_v1
        path = figures / f"rl_curves_{stem}_{algo}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> None:
    """Run what is not yet finished (unless ``--report-only``), then print the table and draw the figures."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--ppo-timesteps", type=int, default=32_768)
    parser.add_argument("--sac-timesteps", type=int, default=12_288)
    parser.add_argument("--episodes", type=int, default=60, help="evaluation episodes per mode and seed")
    parser.add_argument("--n-envs", type=int, default=16, help="PPO's envs in the native vector env")
    parser.add_argument("--sac-n-envs", type=int, default=None, help="SAC's envs (default: SAC_N_ENVS)")
    parser.add_argument("--window", type=int, default=16, help="episodes in SB3's return mean (stats_window_size)")
    parser.add_argument("--out", default="runs/rl_learning_curves")
    parser.add_argument("--figures", default="docs/reports/figures")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--report-only", action="store_true", help="tables and figures from the finished runs")
    parser.add_argument(
        "--intervention-penalty",
        type=float,
        default=0.0,
        help="subtract this from the learner's reward on every overridden step (filtered runs; default 0)",
    )
    parser.add_argument("--version", default="v0", choices=("v0", "v1"), help="the envs' version (v1: -v1's defaults)")
    parser.add_argument("--scenarios", nargs="+", default=list(PPO_SCENARIOS), choices=PPO_SCENARIOS)
    parser.add_argument("--algos", nargs="+", default=["ppo", "sac"], choices=("ppo", "sac"))
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    args = parser.parse_args(argv)
    counts = (args.seeds, args.ppo_timesteps, args.sac_timesteps, args.episodes, args.n_envs, args.window)
    if min(counts) < 1 or (args.sac_n_envs is not None and args.sac_n_envs < 1):
        parser.error("--seeds, the timesteps, --episodes, --n-envs, --sac-n-envs and --window must be positive")
    import torch

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    if not args.report_only:
        ppo = tuple(s for s in PPO_SCENARIOS if s in args.scenarios) if "ppo" in args.algos else ()
        sac = tuple(s for s in SAC_SCENARIOS if s in args.scenarios) if "sac" in args.algos else ()
        for run in plan(args.seeds, ppo, sac, tuple(args.modes), args.version, args.intervention_penalty):
            steps, n_envs = (
                (args.ppo_timesteps, args.n_envs)
                if run.algo == "ppo"
                else (args.sac_timesteps, args.sac_n_envs or SAC_N_ENVS[run.scenario])
            )
            done = result_path(out, run).exists()
            result = run_one(run, steps, out, args.episodes, n_envs, args.window)
            if not done:
                s = result["summary"]
                print(
                    f"{run.name}: {s['timesteps']:,} steps, {s['cpu_time_s']:.0f} CPU s, "
                    f"{s['failures_from_safe_starts']} of {s['safe_start_episodes']} safe starts failed",
                    flush=True,
                )
    results = load_results(out)
    cpu = sum(r.get("cpu_s", 0.0) for r in results)
    print(f"{len(results)} finished runs, {cpu / 60:.1f} CPU minutes in all (training and evaluation)\n")
    print("\n".join(training_table(results)) + "\n")
    print("\n".join(evaluation_table(results)))
    for path in plot(results, Path(args.figures)):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
