"""Air3D's filtered closed loop against the grid solver's worst-case pursuer, from grid-safe starts.

    python benchmarks/air3d_grid_pursuer.py [--grid 61 61 32] [--starts-per-beta 200] [--method lookahead]

Truth the model did not write: hj_reachability solves the Air3D BRT at each of nine β (five of
them never in any benchmark or test: ±1.125, ±0.375, ...), on [−1.5, 1.5]² × [−π, π). From
states the *grid* calls safe (V_grid > 0.05 at τ = T, |x1|, |x2| ≤ 0.9), a random evader policy
runs under the model's adaptive filter for 1 s (dt = 0.005 s) while the pursuer plays d* from
the grid's own gradient (ω_p = −3 sign ∂V_grid/∂x3, multilinear interpolation). Counted: episodes
whose distance reaches the collision radius, per β, with 95 % Wilson intervals. The grid
solutions are cached under ``benchmarks/.cache``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from filters import load_value_function
from filters.assurance.falsify import rollout
from filters.assurance.grid_agreement import grid_gradient
from filters.assurance.grid_solver import GridSolution, interpolate_grid, solve_brt_on_grid_cached
from filters.assurance.statistics import wilson_interval

BETAS = (-1.5, -1.125, -0.75, -0.375, 0.0, 0.375, 0.75, 1.125, 1.5)
BOX = 1.5


def grid_pursuer(solutions: dict[float, GridSolution]):
    """d*(x) = −3 sign(∂V_grid/∂x3) at each state's β (the pursuer turns where the grid says V falls)."""
    slopes = {}
    for beta, solution in solutions.items():
        heading_slope = grid_gradient(solution)[..., 2]
        slopes[beta] = GridSolution(solution.coordinates, solution.times[-1:], heading_slope[None], solution.params)

    def act(states: np.ndarray, params: np.ndarray, t: float) -> np.ndarray:
        out = np.zeros((len(states), 1))
        for beta, slope in slopes.items():
            rows = np.isclose(params[:, 0], beta)
            if rows.any():
                out[rows, 0] = -3.0 * np.sign(interpolate_grid(slope, states[rows]))
        return out

    return act


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid", type=int, nargs=3, default=(61, 61, 32))
    parser.add_argument("--starts-per-beta", type=int, default=200)
    parser.add_argument("--method", choices=["gradient", "lookahead"], default="lookahead")
    parser.add_argument("--lookahead-time", type=float, default=0.05)
    parser.add_argument("--policy", choices=["random", "zero"], default="random")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    vf = load_value_function("air3d")
    low, high = np.array([-BOX, -BOX, -np.pi]), np.array([BOX, BOX, np.pi])
    begin = time.perf_counter()
    solutions = {
        beta: solve_brt_on_grid_cached(vf.system, [beta], tuple(args.grid), low, high, "benchmarks/.cache")
        for beta in BETAS
    }
    solved = time.perf_counter() - begin
    rng = np.random.default_rng(args.seed)
    starts, params = [], []
    for beta, solution in solutions.items():
        candidates = rng.uniform([-0.9, -0.9, -np.pi], [0.9, 0.9, np.pi], (20 * args.starts_per_beta, 3))
        safe = candidates[interpolate_grid(solution, candidates) > 0.05][: args.starts_per_beta]
        starts.append(safe)
        params.append(np.full((len(safe), 1), beta))
    starts, params = np.concatenate(starts), np.concatenate(params)
    begin = time.perf_counter()
    result = rollout(
        vf,
        starts,
        params,
        grid_pursuer(solutions),
        horizon_s=1.0,
        dt=0.005,
        policy=args.policy,
        filter_kwargs={"method": args.method}
        if args.method == "gradient"
        else {"method": "lookahead", "lookahead_time": args.lookahead_time},
        seed=args.seed,
    )
    simulated = time.perf_counter() - begin
    collided = result.outcome <= 0
    print(
        f"grid {tuple(args.grid)} ({solved:.0f} s to solve or load), {len(starts)} grid-safe starts, "
        f"{args.policy} policy, {args.method} filter (look-ahead {args.lookahead_time} s), grid worst-case pursuer, "
        f"1 s at dt 0.005 ({simulated:.0f} s)"
    )
    print("| β | collisions (95 % CI) |\n|---|---|")
    for beta in BETAS:
        rows = np.isclose(params[:, 0], beta)
        k, n = int(collided[rows].sum()), int(rows.sum())
        lo, hi = wilson_interval(k, n)
        print(f"| {beta:+.3f} | {k} of {n}: {100 * k / n:.2f} % ({100 * lo:.2f}–{100 * hi:.2f}) |")
    k, n = int(collided.sum()), len(collided)
    lo, hi = wilson_interval(k, n)
    print(f"| all | {k} of {n}: {100 * k / n:.2f} % ({100 * lo:.2f}–{100 * hi:.2f}) |")


if __name__ == "__main__":
    main()
