"""The safety filter's two ways to act, compared in closed loop: one gradient vs a one-step minimax on V.

    python benchmarks/filter_methods.py [--scenario air3d] [--episodes 500] [--max-time 2]

``gradient``: the override is u*(∇V) at the current state. ``lookahead``: every candidate
control (the policy's, u*, the control set's extreme points) is scored by its worst successor
margin after ``lookahead_time`` over the candidate disturbances (d*, the disturbance set's
extreme points), in one network query; the policy passes if its score beats the threshold.

The policy is random (it knows nothing of safety), β is constant within an episode (random
across episodes: no β drop can put a safe state inside the tube), and the pursuers are the
model's own worst case (d* from ∇V at the true β) and pure pursuit. Reported: collisions from
starts the model calls safe, with 95 % Wilson intervals, and the share of overridden steps.
"""

from __future__ import annotations

import argparse
import time

from filters import load_value_function
from filters.assurance.evaluate import evaluate
from filters.assurance.rollouts import random_policy
from filters.assurance.statistics import wilson_interval


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--max-time", type=float, default=2.0)
    parser.add_argument("--pursuers", nargs="+", default=["worst_case", "pure_pursuit"])
    parser.add_argument("--methods", nargs="+", default=["gradient", "lookahead"])
    args = parser.parse_args()
    vf = load_value_function(args.scenario)
    print("| pursuer | filter action | collisions from safe starts (95 % CI) | steps overridden | wall-clock |")
    print("|---|---|---|---|---|")
    for pursuer in args.pursuers:
        for method in args.methods:
            start = time.perf_counter()
            _, results = evaluate(
                args.scenario,
                args.episodes,
                vf,
                seed=0,
                modes=("adaptive",),
                progress=False,
                policy=random_policy(0),
                env_overrides={"beta_schedule": "random_constant", "max_time": args.max_time, "pursuer": pursuer},
                filter_kwargs={"method": method},
            )
            safe = [r for r in results if r.started_safe]
            failures = sum(r.failure for r in safe)
            low, high = wilson_interval(failures, len(safe))
            overridden = sum(r.filtered_steps for r in results) / max(1, sum(r.steps for r in results))
            rate = 100 * failures / max(1, len(safe))
            print(
                f"| {pursuer} | {method} | {failures} of {len(safe)}: {rate:.2f} % ({100 * low:.2f}–{100 * high:.2f}) "
                f"| {100 * overridden:.1f} % | {time.perf_counter() - start:.0f} s |",
                flush=True,
            )


if __name__ == "__main__":
    main()
