"""The value at given states from a grid solver (hj_reachability) and from the shipped model.

    python benchmarks/grid_value_at.py air3d --beta -1.3074 --state 0.3171 -0.3684 2.2707 \
        [--state ...] [--grid 101 101 61] [--time-to-go 1.0]

An independent check of a single verdict: whether a state lies inside the tube at one β (V < 0
for an avoid problem), by the grid solver on the system's own box, beside the network's value.
Used for the Air3D training failure of ``docs/reports/2026-12-24-rl-learning-curves.md``: the
state after the turn-rate drop. Needs the ``verify`` extra. A grid of 101 × 101 × 61 over Air3D's
box takes about 5 minutes on one core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from filters import load_value_function
from filters.assurance.grid_solver import interpolate_grid, solve_brt_on_grid
from safe_envs.scenarios import get_system


def grid_and_model_values(
    scenario: str, beta: np.ndarray, states: np.ndarray, grid: tuple[int, ...], time_to_go: float
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """V at ``states`` (N, n) and β from the grid solver and from the shipped model, and the grid's spacing."""
    system = get_system(scenario)
    if not 0.0 < time_to_go <= system.horizon:
        raise ValueError(f"time_to_go must lie in (0, {system.horizon}] s, got {time_to_go}")
    solution = solve_brt_on_grid(system, beta, grid, times=np.array([0.0, time_to_go]))
    grid_values = interpolate_grid(solution, states)
    params = np.broadcast_to(beta, (len(states), system.beta_dim))
    model_values = np.asarray(load_value_function(scenario).value(states, params, time_to_go), dtype=np.float64)
    return grid_values, model_values, [float(axis[1] - axis[0]) for axis in solution.coordinates]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario")
    parser.add_argument("--beta", type=float, nargs="+", required=True)
    parser.add_argument("--state", type=float, nargs="+", action="append", required=True)
    parser.add_argument("--grid", type=int, nargs="+", default=None, help="points per state dimension")
    parser.add_argument("--time-to-go", type=float, default=None, help="default: the model's horizon")
    args = parser.parse_args(argv)
    system = get_system(args.scenario)
    states = np.array(args.state, dtype=np.float64)
    if states.shape[1] != system.state_dim:
        parser.error(f"each --state needs {system.state_dim} numbers for {args.scenario}")
    grid = tuple(args.grid) if args.grid else (101,) * system.state_dim
    start = time.process_time()
    time_to_go = system.horizon if args.time_to_go is None else args.time_to_go
    grid_values, model_values, spacing = grid_and_model_values(
        args.scenario, np.array(args.beta), states, grid, time_to_go
    )
    print(f"{args.scenario} at beta {args.beta}, time-to-go {time_to_go} s, grid {grid} (spacing {spacing})")
    for state, grid_value, model_value in zip(states, grid_values, model_values, strict=True):
        print(f"  state {state.tolist()}: grid V {grid_value:+.4f}, model V {model_value:+.4f}")
    print(f"{time.process_time() - start:.0f} CPU s")


if __name__ == "__main__":
    main()
