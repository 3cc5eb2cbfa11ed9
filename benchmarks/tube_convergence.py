"""Has the tube converged by the model's horizon? V(·, T) against V(·, T − ΔT), per scenario.

    python benchmarks/tube_convergence.py [--model air3d three_vehicle] [--samples 100000] [--delta 0.1]

A receding-horizon filter keeps whole episodes safe only if its tube is (nearly) invariant, i.e.
if the BRT has stopped growing by T: then {V(·, T) > 0} is a controlled-invariant set. For each
model this prints, on uniform samples of the state box and β, the share of the box inside the
tube {V ≤ 0} (unsafe for avoid, reachable for reach problems) at several τ and the share that
joins it between T − ΔT and T (zero for a converged tube).
"""

from __future__ import annotations

import argparse

import numpy as np

from filters import load_value_function


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", nargs="+", default=["air3d", "three_vehicle"], help="scenarios or model folders")
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--delta", type=float, default=0.1, help="ΔT (s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print("| model | T | tube share at τ = T/4, T/2, 3T/4, T | joins in the last ΔT | per second |")
    print("|---|---|---|---|---|")
    for name in args.model:
        vf = load_value_function(name)
        system, horizon = vf.system, vf.horizon
        if not 0 < args.delta < horizon:
            parser.error(f"--delta must lie in (0, {horizon:g}) for {name}")
        rng = np.random.default_rng(args.seed)
        states = rng.uniform(system.state_low, system.state_high, (args.samples, system.state_dim))
        params = rng.uniform(system.param_low, system.param_high, (args.samples, system.param_dim))
        inside = {tau: vf.value(states, params, horizon=tau) <= 0 for tau in np.linspace(0.25, 1, 4) * horizon}
        before = vf.value(states, params, horizon=horizon - args.delta) <= 0
        joined = float(np.mean(inside[horizon] & ~before))
        shares = ", ".join(f"{100 * np.mean(v):.2f} %" for v in inside.values())
        print(
            f"| {vf.scenario} ({name}) | {horizon:g} s | {shares} | {100 * joined:.2f} % of the box "
            f"| {100 * joined / args.delta:.2f} %/s |"
        )


if __name__ == "__main__":
    main()
