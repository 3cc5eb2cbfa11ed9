"""Falsifying the filtered closed loop of the avoid games from certified-safe starts.

    python benchmarks/falsify.py [--scenarios air3d three_vehicle] [--starts 400] [--samples 16] [--iterations 3]

For each scenario, starts are drawn uniformly from the set the model certifies ({V > δ}, δ the
certified level), and :func:`filters.falsify.falsify` searches (CEM by default) for pursuer
turn-rate sequences, piecewise constant over ``--segments`` pieces, that drive the loop
"random policy → default safety filter → dynamics" into collision within one horizon. The
model's own d* feedback is one of the candidates. Reported: violations among the starts with
the 95 % Wilson interval, next to the certificate's ε (a bound on the share of the certified set
from which the *model's own* optimal play fails: a different claim, shown for scale), the worst
min l found, the share of starts where the search found a worse outcome than d*, and wall-clock.

The defaults take about two minutes per scenario on a busy core; scale up with the flags.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from filters import load_value_function
from filters.falsify import falsify
from filters.verify import _sample_accepted


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["air3d", "three_vehicle"])
    parser.add_argument("--starts", type=int, default=400, help="certified-safe starts per scenario")
    parser.add_argument("--samples", type=int, default=16, help="candidate sequences per start and round")
    parser.add_argument("--iterations", type=int, default=3, help="CEM rounds")
    parser.add_argument("--segments", type=int, default=8, help="pieces of a piecewise-constant sequence")
    parser.add_argument("--method", choices=["cem", "random"], default="cem")
    parser.add_argument("--horizon", type=float, default=1.0, help="simulated time (s)")
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the default spares busy cores)")
    args = parser.parse_args(argv)
    for name in ("starts", "samples", "iterations", "segments", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    torch.set_num_threads(args.threads)

    print(
        f"falsifier: {args.method}, {args.samples} sequences × {args.iterations if args.method == 'cem' else 1} "
        f"round(s) per start, {args.segments} segments, horizon {args.horizon:g} s, dt {args.dt:g} s, "
        "random policy, default (look-ahead) filter"
    )
    columns = ["scenario", "starts", "violations", "rate (95 % CI)", "certificate ε", "worst min l", "search beat d*"]
    print("| " + " | ".join([*columns, "wall-clock"]) + " |")
    print("|---|---|---|---|---|---|---|---|")
    for scenario in args.scenarios:
        begin = time.perf_counter()
        vf = load_value_function(scenario)
        if vf.problem != "avoid" or vf.certified_level is None:
            parser.error(f"{scenario}: the benchmark covers certified avoid games")
        rng = np.random.default_rng(args.seed)
        starts, params = _sample_accepted(vf, args.starts, vf.certified_level, rng)
        result = falsify(
            vf,
            starts,
            params,
            horizon_s=args.horizon,
            dt=args.dt,
            policy="random",
            method=args.method,
            samples=args.samples,
            iterations=args.iterations,
            segments=args.segments,
            seed=args.seed,
        )
        low, high = result.ci
        epsilon = vf.metadata["certification"]["epsilon"]
        beaten = np.mean(result.outcome < result.model_adversary_outcome - 1e-9)
        print(
            f"| {scenario} | {result.count} | {result.violations} | {100 * result.rate:.2f} % "
            f"({100 * low:.2f}–{100 * high:.2f} %) | {epsilon:.1e} | {result.outcome.min():.4f} "
            f"| {100 * beaten:.0f} % of starts | {time.perf_counter() - begin:.0f} s |",
            flush=True,
        )


if __name__ == "__main__":
    main()
