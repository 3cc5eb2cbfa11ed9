"""Falsifying the filtered closed loop from certified starts.

    python benchmarks/falsify.py [--scenarios air3d three_vehicle] [--starts 400] [--samples 16] [--rounds 3]
    python benchmarks/falsify.py --scenarios rocket_landing --vary-beta --certified-moves-only
    python benchmarks/falsify.py --starts 4000 --backend ray [--address auto]

The rocket has no disturbance: its adversary is the pad's schedule (``--vary-beta``), and with
``--certified-moves-only`` (also spelled ``--recoverable-only``) a pad move is refused where it
would leave the rocket outside the certified set at the new pad position. "worst outcome"
is min l over the rollout for avoid games and, for reach, the largest final min l (> 0: a miss).

For each scenario, starts are drawn uniformly from the set the model certifies ({V > δ}, δ the
certified level), and :func:`filters.assurance.falsify.falsify` searches (CEM by default) for pursuer
turn-rate sequences, piecewise constant over ``--segments`` pieces, that drive the loop
"random policy → default safety filter → dynamics" into collision within one horizon. The
model's own d* feedback is one of the candidates. Reported: violations among the starts with
the 95 % Wilson interval and the one-sided 95 % bound (the smallest rate that so few
violations rule out: what to hold against ε), next to the certificate's ε (a bound on the
share of the certified set from which the *model's own* optimal play fails: a different claim,
shown for scale), the worst min l found, the share of starts where the search found a worse
outcome than d*, and wall-clock.

The defaults take about two minutes per scenario on a busy core; scale up with the flags, and out
to a cluster with ``--backend ray`` (:mod:`filters.assurance.backend`: the same table, Ray tasks).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments
from filters.assurance.falsify import CHUNK_ROWS, falsify
from filters.assurance.sampling import sample_accepted
from filters.assurance.statistics import binomial_tail_epsilon
from filters.guard.convention import default_threshold


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["air3d", "three_vehicle"])
    parser.add_argument("--starts", type=int, default=400, help="certified-safe starts per scenario")
    parser.add_argument("--samples", type=int, default=16, help="candidate sequences per start and round")
    parser.add_argument(
        "--rounds", "--iterations", type=int, default=3, help="CEM rounds (--iterations: its former name)"
    )
    parser.add_argument("--segments", type=int, default=8, help="pieces of a piecewise-constant sequence")
    parser.add_argument("--method", choices=["cem", "random"], default="cem")
    parser.add_argument(
        "--horizon", type=float, default=None, help="simulated time (s; default: the model's horizon T)"
    )
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument(
        "--vary-beta", action="store_true", help="the adversary also picks β per segment (within the trained box)"
    )
    parser.add_argument(
        "--certified-moves-only",
        "--recoverable-only",
        action="store_true",
        help="with --vary-beta: refuse β changes that leave the state outside the certified set at the new β",
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="the filter's level (as a margin), and the starts' (default: the certified level)",
    )
    parser.add_argument("--model", default=None, help=f"one scenario's {MODEL_HELP}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads of the serial run (the default spares busy cores)"
    )
    parser.add_argument(
        "--chunk-rows",
        type=int,
        default=CHUNK_ROWS,
        help="rollouts per chunk (one task on a backend); the same chunks give the same table on every backend",
    )
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    for name in ("starts", "samples", "rounds", "segments", "threads", "chunk_rows"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.model is not None and len(args.scenarios) != 1:
        parser.error("--model names one model: pass one scenario with it")
    torch.set_num_threads(args.threads)
    backend = backend_from_arguments(parser, args)

    horizon = "the model's T" if args.horizon is None else f"{args.horizon:g} s"
    print(
        f"falsifier: {args.method}, {args.samples} sequences × {args.rounds if args.method == 'cem' else 1} "
        f"round(s) per start, {args.segments} segments, horizon {horizon}, dt {args.dt:g} s, "
        "random policy, default (look-ahead) filter"
    )
    columns = ["scenario", "starts", "violations", "rate (95 % CI)", "one-sided 95 % bound", "certificate ε"]
    columns += ["worst outcome", "search beat d*", "wall-clock"]
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    with backend:
        for scenario in args.scenarios:
            _falsify_scenario(parser, args, scenario, backend)


def _falsify_scenario(
    parser: argparse.ArgumentParser, args: argparse.Namespace, scenario: str, backend: Backend
) -> None:
    """One row of the table: the falsifier from ``--starts`` certified starts of ``scenario``."""
    begin = time.perf_counter()
    vf = model_from_arguments(parser, scenario, args.model)
    if vf.certified_level is None:
        parser.error(f"{scenario}: the benchmark starts from a model's certified set, and this one has none")
    if not vf.system.has_disturbance and not args.vary_beta:
        parser.error(f"{scenario} has no disturbance: its adversary is a β schedule (--vary-beta)")
    rng = np.random.default_rng(args.seed)
    # the certified set as a margin level: V > δ (avoid), V < δ (reach)
    threshold = default_threshold(vf) if args.threshold is None else args.threshold
    starts, params = sample_accepted(vf, args.starts, threshold, rng, as_filtered=True)
    result = falsify(
        vf,
        starts,
        params,
        # the starts are judged by V at the model's T: an episode shorter than that would count a
        # start that needs all of T to arrive as a miss
        horizon_s=vf.horizon if args.horizon is None else args.horizon,
        dt=args.dt,
        policy="random",
        method=args.method,
        samples=args.samples,
        rounds=args.rounds,
        segments=args.segments,
        vary_beta=args.vary_beta,
        certified_moves_only=args.certified_moves_only,
        filter_kwargs=None if args.threshold is None else {"threshold": args.threshold},
        seed=args.seed,
        chunk_rows=args.chunk_rows,
        backend=backend,
        progress=True,
    )
    low, high = result.ci
    # the rate that this many violations rules out with 95 % confidence: comparable to ε
    bound = binomial_tail_epsilon(result.count, result.violations, 0.05)
    epsilon = vf.metadata["certification"]["epsilon"]
    if result.model_adversary_outcome is None:
        beaten = "– (no d*)"
    else:
        beaten = f"{100 * np.mean(result.outcome < result.model_adversary_outcome - 1e-9):.0f} % of starts"
    worst = result.outcome.min() if vf.problem == "avoid" else result.outcome.max()
    print(
        f"| {scenario} | {result.count} | {result.violations} | {100 * result.rate:.2f} % "
        f"({100 * low:.2f}–{100 * high:.2f} %) | {100 * bound:.3f} % | {epsilon:.1e} | {worst:.4f} "
        f"| {beaten} | {time.perf_counter() - begin:.0f} s |",
        flush=True,
    )


if __name__ == "__main__":
    main()
