"""How far Air3D's tube reaches at each β, by hj_reachability on two grids, against the env's drop table.

    python benchmarks/air3d_tube_radii.py [--beta -1.5 ...]

``ParamAir3D-v1`` holds a turn-rate drop until the pursuer is farther than the tube's radius at
the new β (:data:`safe_envs.envs.air3d_schedules.TUBE_RADII`). This solves the 1 s value at each
table β on two grids, each on a box wider than the tube: 73 × 73 × 41 points on |x1|, |x2| ≤ 1.8 m
(spacing 0.05 m) and 113 × 113 × 51 on 1.4 m (0.025 m). On each it takes the largest distance of
a grid point where V ≤ :data:`LEVEL` (0.075 m). The radius the table needs (:func:`needed_radius`)
is the larger of the two, plus half a fine cell's diagonal in (x1, x2), rounded up to 0.01 m:
beyond it the nearest grid point has V > LEVEL. The interpolation bound printed beside it (the
largest change of V across half a fine cell, from its differences along x1, x2 and x3 near the
tube) is below LEVEL, so V > 0 between the grid points too: outside the tube. The zero level itself
is left alone: on a plateau of V just below zero it moves by a cell between the grids. About 6.5 CPU
minutes a β.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from filters.assurance.grid_solver import solve_brt_on_grid
from safe_envs.envs.air3d_schedules import TUBE_RADII
from safe_envs.scenarios import get_system

#: V (m) the grid points beyond a table radius exceed
LEVEL = 0.075
#: (points in x1, x2, x3; the box's half width in x1 and x2, m): the coarse and the fine grid
GRIDS = (((73, 73, 41), 1.8), ((113, 113, 51), 1.4))


def tube_radius(beta: float, grid: tuple[int, int, int], half_width: float) -> tuple[float, float, float]:
    """At ``beta`` on one grid: the largest ‖(x1, x2)‖ of a grid point with V ≤ LEVEL, the spacing in
    x1, and the most V changes across half a cell near the tube (|V| < 0.2), summed over the axes."""
    system = get_system("air3d")
    if half_width <= max(radius for _, radius in TUBE_RADII):
        raise ValueError(f"half_width {half_width} m must exceed the table's largest radius, or the box cuts the tube")
    low, high = np.array([-half_width, -half_width, -np.pi]), np.array([half_width, half_width, np.pi])
    solution = solve_brt_on_grid(system, np.array([beta]), grid, domain_low=low, domain_high=high)
    values, states = solution.values[-1], solution.states()
    distances = np.hypot(states[..., 0], states[..., 1])
    near = np.abs(values) < 0.2
    wrapped = np.concatenate([values, values[..., :1]], axis=2)  # x3 is periodic
    steps = [np.abs(np.diff(values, axis=0)), np.abs(np.diff(values, axis=1)), np.abs(np.diff(wrapped, axis=2))]
    masks = [near[1:] | near[:-1], near[:, 1:] | near[:, :-1], near]
    bound = sum(float(step[mask].max()) / 2 for step, mask in zip(steps, masks, strict=True))
    spacing = float(solution.coordinates[0][1] - solution.coordinates[0][0])
    return float(distances[values <= LEVEL].max()), spacing, bound


def needed_radius(coarse: float, fine: float, fine_spacing: float) -> float:
    """The table radius two grids' radii call for: the larger, plus half a fine cell's diagonal, up to 0.01 m."""
    bound = max(coarse, fine) + math.sqrt(2.0) / 2 * fine_spacing
    return math.ceil(round(bound / 0.01, 9)) * 0.01


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--beta", type=float, nargs="+", default=None, help="default: the table's β")
    args = parser.parse_args(argv)
    table = dict(TUBE_RADII)
    betas = [beta for beta, _ in TUBE_RADII] if args.beta is None else args.beta
    start = time.process_time()
    head = f"| β | V ≤ {LEVEL} within, 0.05 m grid | 0.025 m grid | interpolation bound | radius needed | table |"
    print(head)
    print("|---|---|---|---|---|---|")
    for beta in betas:
        (coarse, _, _), (fine, spacing, bound) = (tube_radius(beta, grid, half_width) for grid, half_width in GRIDS)
        listed = f"{table[beta]:.2f}" if beta in table else "(not in the table)"
        needed = needed_radius(coarse, fine, spacing)
        print(f"| {beta:+.2f} | {coarse:.3f} | {fine:.3f} | {bound:.3f} | {needed:.2f} | {listed} |", flush=True)
    print(f"{time.process_time() - start:.0f} CPU s")


if __name__ == "__main__":
    main()
