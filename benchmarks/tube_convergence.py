"""Has the tube converged by the model's horizon? V(·, T) against V(·, T − ΔT), per scenario.

    python benchmarks/tube_convergence.py [--model air3d three_vehicle] [--samples 100000] [--delta 0.1] [--write]

A receding-horizon filter keeps whole episodes safe only if its tube is (nearly) invariant, i.e.
if the BRT has stopped growing by T: then {V(·, T) > 0} is a controlled-invariant set. For each
model this prints, on uniform samples of the state box and β, the share of the box inside the
tube {V ≤ 0} (unsafe for avoid, reachable for reach problems) at several τ, the share that joins
it between T − ΔT and T and the share that leaves it. The true tube only grows with τ, so what
leaves is the learned V's noise at the tube's edge; the net growth (joins − leaves) per second,
with its standard error, says whether the tube still grows at T
(:class:`filters.model.file_format.TubeGrowth`: by more than three standard errors).

``--write`` stores the measurement in each model's JSON (``validation.tube_convergence``, an
atomic write), where the safety filter reads it: a filter on episodes longer than T over a tube
that still grows then warns at construction.
"""

from __future__ import annotations

import argparse

import numpy as np

from filters import load_value_function
from filters.model.file_format import TubeGrowth, update_metadata


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", nargs="+", default=["air3d", "three_vehicle"], help="scenarios or model folders")
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--delta", type=float, default=0.1, help="ΔT (s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--write", action="store_true", help="store the measurement in each model's JSON")
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error(f"--samples must be at least 1, got {args.samples}")
    models = [load_value_function(name) for name in args.model]
    for name, vf in zip(args.model, models, strict=True):
        if not 0 < args.delta < vf.horizon:
            parser.error(f"--delta must lie in (0, {vf.horizon:g}) for {name}")
    print(
        "| model | T | tube share at τ = T/4, T/2, 3T/4, T | joins in the last ΔT | leaves | net growth per second "
        "| still grows at T |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, vf in zip(args.model, models, strict=True):
        system, horizon = vf.system, vf.horizon
        rng = np.random.default_rng(args.seed)
        states = rng.uniform(system.state_low, system.state_high, (args.samples, system.state_dim))
        params = rng.uniform(system.beta_low, system.beta_high, (args.samples, system.beta_dim))
        inside = {tau: vf.value(states, params, horizon=tau) <= 0 for tau in np.linspace(0.25, 1, 4) * horizon}
        before = vf.value(states, params, horizon=horizon - args.delta) <= 0
        growth = TubeGrowth(
            delta_s=args.delta,
            samples=args.samples,
            joined=float(np.mean(inside[horizon] & ~before)),
            left=float(np.mean(before & ~inside[horizon])),
        )
        shares = ", ".join(f"{100 * np.mean(v):.2f} %" for v in inside.values())
        print(
            f"| {vf.scenario} ({name}) | {horizon:g} s | {shares} | {100 * growth.joined:.3f} % of the box "
            f"| {100 * growth.left:.3f} % | {100 * growth.net_per_s:.2f} ± {100 * growth.stderr_per_s:.2f} %/s "
            f"| {'yes' if growth.still_grows else 'no'} |"
        )
        if args.write:
            how = (
                f"V(·, T) ≤ 0 against V(·, T − {args.delta:g} s) ≤ 0 on {args.samples:,} uniform samples of the "
                f"state box and β (seed {args.seed}; benchmarks/tube_convergence.py)"
            )
            record = growth.record(how)
            update_metadata(vf.directory, merge=("validation",), validation={TubeGrowth.RECORD: record})
            print(f"wrote validation.{TubeGrowth.RECORD} to {vf.directory}")


if __name__ == "__main__":
    main()
