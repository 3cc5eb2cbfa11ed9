"""How wide the sound bounds of V are against the cell size, and what a proof at each size costs.

    python benchmarks/proof_bounds.py [--scenario air3d] [--boxes 64] [--max-depth 12]

For boxes of (x, β) of width (high − low) / 2^k at random places of the model's box, k = 0 …
``--max-depth``, it prints the median width of V's enclosure by interval bound propagation (IBP),
by the mean-value form (∩ IBP) and by CROWN-style linear bounds (∩ IBP) (:mod:`filters.model.bounds`),
beside the range of V over 300 sampled points of each box (a lower bound of any sound bound's
width), the seconds per box of each method, and the cells a full subdivision at depth k has
(16^k in 4 dimensions) with the CPU time CROWN would need for them all. The sampled points check
soundness as they go: a sampled V outside a bound stops the run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from filters.model.blas_threads import numpy_blas_limit
from filters.model.bounds import IntervalNetwork, evaluation_error
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.value_function import load_value_function

METHODS = ("ibp", "mean_value", "crown")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="air3d")
    parser.add_argument("--boxes", type=int, default=64, help="random boxes per cell size")
    parser.add_argument("--max-depth", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    vf = load_value_function(args.scenario)
    network = NumpyValueNetwork.from_network(vf.network, dtype=np.float64)
    bounds = IntervalNetwork(network, vf.horizon)
    system = vf.system
    low_box = np.concatenate([system.state_low, system.beta_low])
    high_box = np.concatenate([system.state_high, system.beta_high])
    n, dims = system.state_dim, len(low_box)
    slack = evaluation_error(network, vf.horizon)
    rng = np.random.default_rng(args.seed)
    print(f"{args.scenario}: median width of V's enclosure over {args.boxes} random boxes per size")
    header = (
        "  k  width(x0)      IBP  mean-value     CROWN  sampled  IBP s/box  MV s/box  CROWN s/box   cells  CROWN CPU"
    )
    print(header)
    for k in range(args.max_depth + 1):
        width = (high_box - low_box) / 2**k
        low = rng.uniform(low_box, high_box - width, (args.boxes, dims))
        high = low + width
        points = low[:, None] + rng.uniform(0, 1, (args.boxes, 300, dims)) * width
        flat = points.reshape(-1, dims)
        sampled = network.value(flat[:, :n], vf.horizon, flat[:, n:]).reshape(args.boxes, -1)
        widths, seconds = {}, {}
        for method in METHODS:
            started = time.process_time()
            with numpy_blas_limit():  # as the prover runs them: small products, one BLAS thread
                v_low, v_high = bounds.value_bounds(low, high, method)
            seconds[method] = (time.process_time() - started) / args.boxes
            if np.any(sampled < v_low[:, None] - slack) or np.any(sampled > v_high[:, None] + slack):
                raise SystemExit(f"unsound {method} bound at k = {k}")
            widths[method] = float(np.median(v_high - v_low))
        cells = float(2 ** (dims * k))
        print(
            f"{k:3d}  {width[0]:9.2e}  {widths['ibp']:7.3f}  {widths['mean_value']:10.3e}  {widths['crown']:8.2e}"
            f"  {np.median(sampled.max(1) - sampled.min(1)):7.2e}  {seconds['ibp']:9.1e}  {seconds['mean_value']:8.1e}"
            f"  {seconds['crown']:11.1e}  {cells:6.1e}  {cells * seconds['crown']:9.2e} s"
        )


if __name__ == "__main__":
    main()
