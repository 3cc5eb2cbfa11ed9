"""An independent check of the proof file: is any sampled state of a proved cell unsafe by the grid?

    python benchmarks/proof_grid_check.py [--cells trained_models/air3d/proved_cells.npz]
        [--betas -1.5 0 1] [--grid 71 71 44] [--per-cell 4] [--cache benchmarks/.cache]

For each β, hj_reachability solves Air3D's BRT on a grid (on x1, x2 ∈ [−1.5, 1.5], the tube at
τ = T; :mod:`filters.assurance.grid_solver`, cached). In every proved cell (SAFE or INTO_S) whose β
interval holds that β, ``--per-cell`` uniform states are drawn at that β; those in S (V ≥ δ by
the network's float64 copy) are the states the proof speaks for, and the grid's value at each
(multilinear interpolation) says whether the pursuer can force a collision within the horizon
(V_grid ≤ 0). It prints, per β, how many states were checked, how many the grid calls unsafe
(V_grid ≤ 0) and how many lie within ``--band`` of its boundary (the grid's own error), and the
smallest V_grid among them, and the same count over every sampled state of the proved cells (S's
or not). The grid is independent of the network and of the bounds: the truth
the proof is checked against, up to its resolution.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from filters.assurance.grid_solver import interpolate_grid, solve_brt_on_grid_cached
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import PROVED_KINDS, ProvedCells
from filters.model.value_function import load_value_function

CACHE = Path(__file__).resolve().parent / ".cache"


def check_beta(vf, cells: ProvedCells, beta: float, grid_shape, per_cell: int, band: float, rng) -> dict:
    """One β's row: the sampled states of S in proved cells, and what the grid says of them."""
    system = vf.system
    low, high = cells.cell_bounds(cells.depth, cells.index)
    chosen = np.isin(cells.kind, PROVED_KINDS) & (low[:, 3] <= beta) & (high[:, 3] >= beta)
    low, high = low[chosen, :3], high[chosen, :3]
    points = low[:, None] + rng.uniform(0, 1, (len(low), per_cell, 3)) * (high - low)[:, None]
    states = points.reshape(-1, 3)
    params = np.full((len(states), 1), beta)
    network = NumpyValueNetwork.from_network(vf.network, dtype=np.float64)
    in_s = network.value(states, vf.horizon, params) >= cells.level
    solution = solve_brt_on_grid_cached(
        system, np.array([beta]), tuple(grid_shape), np.array([-1.5, -1.5, -np.pi]), np.array([1.5, 1.5, np.pi]),
        str(CACHE),
    )  # fmt: skip
    every_value = interpolate_grid(solution, states)
    grid_value = every_value[in_s]
    return {
        "states": len(states),
        "grid_unsafe_any": int(np.sum(every_value <= 0)),
        "beta": beta,
        "cells": int(chosen.sum()),
        "states_in_s": int(in_s.sum()),
        "grid_unsafe": int(np.sum(grid_value <= 0)),
        "within_band": int(np.sum(grid_value <= band)),
        "min_grid_value": float(grid_value.min(initial=np.inf)),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default="trained_models/air3d/proved_cells.npz")
    parser.add_argument("--betas", type=float, nargs="+", default=[-1.5, 0.0, 1.0])
    parser.add_argument("--grid", type=int, nargs=3, default=[71, 71, 44])
    parser.add_argument("--per-cell", type=int, default=4)
    parser.add_argument("--band", type=float, default=0.02, help="the grid's error band (about one cell)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    vf = load_value_function("air3d")
    cells = ProvedCells.load(args.cells, tuple(vf.system.periodic_dims))
    rng = np.random.default_rng(args.seed)
    print(f"proof file {args.cells}: level {cells.level:.6g}, grid {tuple(args.grid)} on [-1.5, 1.5]^2 x [-pi, pi]")
    print("   beta  proved cells  states of S  grid unsafe  within band  min V_grid  (all states: n, unsafe)")
    for beta in args.betas:
        row = check_beta(vf, cells, beta, args.grid, args.per_cell, args.band, rng)
        print(
            f"{row['beta']:7.3f}  {row['cells']:12d}  {row['states_in_s']:11d}  {row['grid_unsafe']:11d}"
            f"  {row['within_band']:11d}  {row['min_grid_value']:10.4f}  ({row['states']}, {row['grid_unsafe_any']})"
        )


if __name__ == "__main__":
    main()
