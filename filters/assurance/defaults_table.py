"""No filter, the nominal filter and the adaptive filter in every shipped scenario, at the defaults.

    python -m filters.assurance.defaults_table [--episodes 200] [--seed 0] [--version v1] [--scenarios air3d ...]

Each scenario runs the rollout evaluation (:func:`filters.assurance.evaluate.evaluate`) at the
defaults of its env's ``--version`` (``v1``, the default: the ``-v1`` ids' registered defaults
replace the evaluation's settings they name, :meth:`safe_envs.ScenarioSpec.version_overrides`;
``v0``: the evaluation's settings as they are), with its task policy and its shipped model. The
table gives, per scenario, how many episodes start safe (outside the tube at the initial β, by the
filter's own judgement) and the failure rate over those starts with its 95 % Wilson interval for
each mode, then the share of steps the adaptive filter overrides and how often it had no safe
option. One line per scenario, so the table can go in a README as it is printed.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from filters.assurance.evaluate import evaluate
from filters.assurance.statistics import wilson_interval
from safe_envs.scenarios import get_scenario

__all__ = ["SHIPPED_SCENARIOS", "VERSIONS", "defaults_row", "main", "version_overrides"]

#: the scenarios whose models ship with the library
SHIPPED_SCENARIOS = ("air3d", "rocket_landing", "human_robot", "three_vehicle")
#: the env versions the table runs (``v0``: the rows before the ``-v1`` defaults)
VERSIONS = ("v0", "v1")

_HEADER = (
    "| scenario | safe starts | failures from safe starts: none | nominal | adaptive "
    "| task success: none / adaptive | steps overridden (adaptive) | no safe option (adaptive episodes) |\n"
    "|---|---|---|---|---|---|---|---|"
)


def safe_start_failures(summary: dict[str, float]) -> str:
    """``k of n (p %, low–high)`` of the safe-start failures, or a dash without safe starts."""
    count = int(summary["safe_start_episodes"])
    if count == 0:
        return "–"
    failures = round(summary["safe_start_failure_rate"] * count)
    low, high = wilson_interval(failures, count)
    return f"{failures} ({100 * failures / count:.1f} %, {100 * low:.1f}–{100 * high:.1f})"


def defaults_row(scenario: str, summaries: dict[str, dict[str, float]]) -> str:
    """The table's line for one scenario from its evaluation's summaries (modes none, nominal, adaptive)."""
    adaptive = summaries["adaptive"]
    episodes = int(adaptive["episodes"])
    failure = get_scenario(scenario).failure_key
    return (
        f"| {scenario} ({failure}) | {int(adaptive['safe_start_episodes'])} of {episodes} "
        f"| {safe_start_failures(summaries['none'])} | {safe_start_failures(summaries['nominal'])} "
        f"| {safe_start_failures(adaptive)} "
        f"| {100 * summaries['none']['success_rate']:.1f} / {100 * adaptive['success_rate']:.1f} % "
        f"| {100 * adaptive['override_fraction']:.1f} % | {100 * adaptive['no_safe_action_episode_rate']:.1f} % |"
    )


def version_overrides(scenario: str, version: str) -> tuple[str, dict[str, Any]]:
    """The scenario's env id of ``version`` and the env overrides that run its defaults."""
    spec = get_scenario(scenario)
    env_id = spec.version_id(version)
    return env_id, spec.version_overrides(env_id)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200, help="episodes per mode and scenario")
    parser.add_argument("--seed", type=int, default=0, help="the first episode's seed (the others follow it)")
    parser.add_argument("--version", default="v1", choices=VERSIONS, help="the envs' version (v0: the old rows)")
    parser.add_argument("--scenarios", nargs="+", default=list(SHIPPED_SCENARIOS), choices=SHIPPED_SCENARIOS)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    start = time.perf_counter()
    rows, ids = [], []
    for scenario in args.scenarios:
        env_id, overrides = version_overrides(scenario, args.version)
        summaries, _ = evaluate(scenario, args.episodes, seed=args.seed, progress=False, env_overrides=overrides)
        rows.append(defaults_row(scenario, summaries))
        ids.append(env_id)
        print(f"{scenario} ({env_id}): done ({time.perf_counter() - start:.0f} s)", flush=True)
    seeds = f"seeds {args.seed}–{args.seed + args.episodes - 1}"
    print(f"\n{args.episodes} episodes per mode, {seeds}, the defaults of {', '.join(ids)}\n")
    print("\n".join([_HEADER, *rows]))


if __name__ == "__main__":
    main()
