"""The engine that fails at the first moment ``ParamAir3D-v1``'s drop rule admits: the rule's worst case.

    python benchmarks/air3d_failing_engine.py [--episodes 400] [--seed 4100]

``-v1`` holds a turn-rate drop until the pursuer is farther than the tube's radius at the new β
(:mod:`safe_envs.envs.air3d_schedules`). This schedule starts at the nominal β = 1 and asks for the
weakest evader (β = −1.5) at every later step, so the drop falls at the first step the rule lets
it, to the lowest β the distance admits, and again as the pursuer falls back. Everything else is
``-v1``'s: the task policy that heads north blind to safety, the worst-case pursuer (it knows the
true β), starts 0.5–1 m apart, 2 s episodes. It prints, for no filter, the nominal and the
adaptive filter, the failures from safe starts with their 95 % Wilson intervals, the episodes the
evaluation calls unrecoverable (a β change put the state inside the model's new tube), and those
with a step where the filter had no safe option.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a file: the repository root holds the packages
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from filters import load_value_function  # noqa: E402
from filters.assurance.defaults_table import safe_start_failures  # noqa: E402
from filters.assurance.evaluate import MODES, evaluate  # noqa: E402
from safe_envs import get_scenario  # noqa: E402
from safe_envs.schedules import FunctionSchedule  # noqa: E402


def weakest_after_start(t: float) -> np.ndarray:
    """β = 1 (nominal) at t = 0, then −1.5: a request for the weakest evader at every step."""
    return np.array([1.0 if t < 1e-9 else -1.5])


def failing_engine_summaries(episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """The evaluation's summary of every mode on ``-v1``'s defaults with the failing engine's schedule."""
    spec, vf = get_scenario("air3d"), load_value_function("air3d")
    system = vf.system
    overrides = dict(spec.version_overrides("ParamAir3D-v1"))
    overrides["beta_schedule"] = FunctionSchedule(
        system.beta_low, system.beta_high, system.nominal_beta, weakest_after_start
    )
    summaries, _ = evaluate("air3d", episodes, vf, seed=seed, modes=MODES, progress=False, env_overrides=overrides)
    return summaries


def table(summaries: dict[str, dict[str, float]]) -> str:
    """One Markdown row per mode, from :func:`filters.assurance.statistics.summarize`'s summaries."""
    lines = [
        "| filter | safe starts | failures from safe starts | unrecoverable safe starts | no safe option (episodes) |",
        "|---|---|---|---|---|",
    ]
    for mode, summary in summaries.items():
        episodes, safe = int(summary["episodes"]), int(summary["safe_start_episodes"])
        unrecoverable = safe - int(summary["recoverable_episodes"])
        no_safe = round(summary["no_safe_action_episode_rate"] * episodes)
        failures = safe_start_failures(summary)
        lines.append(f"| {mode} | {safe} of {episodes} | {failures} | {unrecoverable} | {no_safe} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=400, help="episodes per mode")
    parser.add_argument("--seed", type=int, default=4100, help="the first episode's seed")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be positive")
    print(table(failing_engine_summaries(args.episodes, args.seed)))


if __name__ == "__main__":
    main()
