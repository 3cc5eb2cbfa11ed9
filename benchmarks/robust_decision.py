"""The look-ahead's replacement rule, before and after issue #46, on the same episodes.

Runs the rollout evaluation (:func:`filters.assurance.evaluate.evaluate`) twice on the same seeds:
with the filter's ``hold_replacement=False`` (a failing policy action replaced by the candidate
with the best one-step score, the rule before #46) and with the default (the candidate whose hold
scores best, :mod:`filters.guard.lookahead_holds`). Prints, per rule and filter mode, the
recoverable episodes that fail, the safe starts that fail and the steps overridden::

    python benchmarks/robust_decision.py --scenario air3d
    python benchmarks/robust_decision.py --scenario gusty_cart --plugin docs/examples/gusty_cart.py \\
        --model runs/gusty_cart/model --episodes 400

``--json PATH`` also writes the summaries.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from filters import load_value_function
from filters.assurance.evaluate import evaluate
from filters.cli import add_plugin_argument, load_plugins

RULES = {"one-step (before)": False, "hold (default)": True}


def _row(rule: str, mode: str, summary: dict[str, float]) -> str:
    recoverable = summary["recoverable_episodes"]
    lost = round(summary["recoverable_failure_rate"] * recoverable)
    safe = summary["safe_start_episodes"]
    safe_lost = round(summary["safe_start_failure_rate"] * safe)
    return (
        f"| {rule} | {mode} | {lost} of {recoverable} ({100 * summary['recoverable_failure_rate']:.1f} %, "
        f"CI {100 * summary['recoverable_ci_low']:.1f}–{100 * summary['recoverable_ci_high']:.1f}) "
        f"| {safe_lost} of {safe} | {100 * summary['override_fraction']:.1f} % "
        f"| {100 * summary['safe_start_override_fraction']:.1f} % |"
    )


def main(argv: list[str] | None = None) -> None:
    load_plugins(argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d")
    add_plugin_argument(parser)
    parser.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-time", type=float, default=None, help="episode length (s) instead of the env's")
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--modes", default="none,nominal,adaptive", help="comma-separated filter modes")
    parser.add_argument("--rules", choices=["both", "before", "default"], default="both", help="which rules to run")
    parser.add_argument("--json", default=None, help="write the summaries here")
    args = parser.parse_args(argv)
    vf = load_value_function(args.model) if args.model else load_value_function(args.scenario)
    overrides = {} if args.max_time is None else {"max_time": args.max_time}
    modes = tuple(args.modes.split(","))
    print("| rule | mode | recoverable episodes failing | safe starts failing | steps overridden | (safe starts) |")
    print("|---|---|---|---|---|---|")
    everything = {}
    chosen = {"both": RULES, "before": dict(list(RULES.items())[:1]), "default": dict(list(RULES.items())[1:])}
    for rule, hold in chosen[args.rules].items():
        start = time.perf_counter()
        summaries, _ = evaluate(
            args.scenario,
            args.episodes,
            vf,
            args.seed,
            threshold=args.threshold,
            modes=modes,
            progress=False,
            env_overrides=overrides,
            filter_kwargs={"hold_replacement": hold},
        )
        for mode, summary in summaries.items():
            print(_row(rule, mode, summary))
        everything[rule] = {**summaries, "seconds": time.perf_counter() - start}
    if args.json:
        Path(args.json).write_text(json.dumps(everything, indent=1))


if __name__ == "__main__":
    main()
