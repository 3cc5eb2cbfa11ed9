"""Tables, CSV files and the bar plot of a rollout evaluation."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from filters.assurance.statistics import EpisodeResult
from safe_envs.scenarios import get_scenario


def format_summary(scenario: str, summaries: dict[str, dict[str, float]]) -> str:
    """A Markdown table, one row per filter mode."""
    failure = get_scenario(scenario).failure_key
    lines = [
        f"| filter | {failure} rate (95% CI) | {failure} rate, safe starts (95% CI) | "
        f"{failure} rate, recoverable (95% CI) | task success | left the workspace (95% CI) | "
        "steps overridden (safe starts) | no safe option: episodes (steps) | mean min clearance |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mode, s in summaries.items():
        lines.append(
            f"| {mode} | {100 * s['failure_rate']:.1f} % "
            f"({100 * s['failure_ci_low']:.1f}–{100 * s['failure_ci_high']:.1f}) "
            f"| {100 * s['safe_start_failure_rate']:.1f} % ({100 * s['safe_start_ci_low']:.1f}–"
            f"{100 * s['safe_start_ci_high']:.1f}) of {s['safe_start_episodes']} "
            f"| {100 * s['recoverable_failure_rate']:.1f} % ({100 * s['recoverable_ci_low']:.1f}–"
            f"{100 * s['recoverable_ci_high']:.1f}) of {s['recoverable_episodes']} "
            f"| {100 * s['success_rate']:.1f} % "
            f"| {100 * s['out_of_bounds_rate']:.1f} % ({100 * s['out_of_bounds_ci_low']:.1f}–"
            f"{100 * s['out_of_bounds_ci_high']:.1f}) "
            f"| {100 * s['override_fraction']:.1f} % "
            f"({100 * s['safe_start_override_fraction']:.1f} %) "
            f"| {100 * s['no_safe_action_episode_rate']:.1f} % ({100 * s['no_safe_action_step_fraction']:.2f} %) "
            f"| {s['mean_min_clearance']:.3f} |"
        )
    return "\n".join(lines)


def write_outputs(out: Path, scenario: str, summaries, results: list[EpisodeResult]) -> None:
    """``episodes.csv``, ``summary.csv`` and ``summary.png`` under ``out``."""
    from filters.viz.plotting import pyplot

    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "episodes.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "seed",
                "mode",
                "failure",
                "success",
                "started_safe",
                "recoverable",
                "out_of_bounds",
                "steps",
                "filtered_steps",
                "no_safe_steps",
                "min_clearance",
                "return",
            ]
        )
        for r in results:
            writer.writerow(
                [
                    r.seed,
                    r.mode,
                    int(r.failure),
                    int(r.success),
                    int(r.started_safe),
                    int(r.recoverable),
                    int(r.out_of_bounds),
                    r.steps,
                    r.filtered_steps,
                    r.no_safe_steps,
                    f"{r.min_clearance:.5f}",
                    f"{r.return_:.4f}",
                ]
            )
    with open(out / "summary.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        keys = list(next(iter(summaries.values())))
        writer.writerow(["mode", *keys])
        for mode, s in summaries.items():
            writer.writerow([mode, *(s[k] for k in keys)])
    failure = get_scenario(scenario).failure_key
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    modes = list(summaries)
    for ax, prefix, title in (
        (axes[0], "failure", f"{failure} rate, all starts"),
        (axes[1], "safe_start", f"{failure} rate, starts outside the tube"),
    ):
        rate_key = "failure_rate" if prefix == "failure" else "safe_start_failure_rate"
        rates = np.array([summaries[m][rate_key] for m in modes])
        errors = np.array(
            [
                [rates[k] - summaries[m][f"{prefix}_ci_low"], summaries[m][f"{prefix}_ci_high"] - rates[k]]
                for k, m in enumerate(modes)
            ]
        ).T.clip(min=0.0)  # the Wilson bounds meet the rate at 0 % and 100 %, up to rounding
        ax.bar(modes, 100 * rates, yerr=100 * errors, capsize=6, color=["#999999", "#d62728", "#1f77b4"][: len(modes)])
        ax.set_ylabel("% of episodes")
        ax.set_title(title)
    fig.suptitle(f"{scenario}: {summaries[modes[0]]['episodes']} episodes per filter mode (95 % Wilson intervals)")
    fig.tight_layout()
    fig.savefig(out / "summary.png", dpi=100)
    plt.close(fig)
