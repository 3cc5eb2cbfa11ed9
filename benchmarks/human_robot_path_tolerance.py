"""The tolerance of the human–robot trajectory check, measured against sampled human paths.

    python benchmarks/human_robot_path_tolerance.py [--cases 512] [--paths 64] [--seed 0] [--write]

The trajectory check (``filters.guard.trajectory``) keeps the robot's disc of radius r clear of
the human's tube at every checked step t: V(·; τ = t, β) above the threshold at the robot's
predicted point and on two rings round it. That is sound if every position the human can reach by
t has V(·; t) ≤ tolerance(t). This script measures the tolerance with something the model did not
compute: human paths from the initial disc, with headings inside the arc the model admits
(re-centred on the goal at every point, as the dynamics say), piecewise constant over random
stretches, a third of them held at an edge or the centre of the arc, Euler at 10 ms; V at every
50 ms of each path. The largest V found at each τ, with a quarter more (and at least 1 mm), is
the tolerance; ``--write`` stores it in the model's JSON (``validation.path_tolerance``), where
the filter reads it.

It also prints why the check tests rings rather than V − r at the robot's point alone: V is not a
distance, and across the tube's edge it grows faster than the distance does, so points within r of
a reachable human position get V − r well above zero.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from filters.model.value_function import load_value_function, update_metadata
from safe_envs.envs.human_robot import COLLISION_RADIUS
from safe_envs.systems.human_robot import arc_half_width

HEADROOM = 1.25  # the tolerance is the largest margin found, a quarter more


def human_paths(system, params: np.ndarray, paths: int, horizon: float, rng: np.random.Generator, dt: float = 0.01):
    """Positions (cases, paths, steps, 2) of sampled human paths and their times (steps,)."""
    cases = len(params)
    steps = int(round(horizon / dt))
    position = np.broadcast_to(params[:, None, :2], (cases, paths, 2)).copy()
    # start anywhere in the initial disc
    angle = rng.uniform(-np.pi, np.pi, (cases, paths))
    radius = system.initial_radius * np.sqrt(rng.uniform(0, 1, (cases, paths)))
    position += radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    width = arc_half_width(params[:, 2], system.arc_table)[:, None]
    kind = rng.integers(0, 3, (cases, paths))  # 0: random stretches, 1: held at an edge, 2: centre
    side = rng.choice([-1.0, 1.0], (cases, paths))
    fraction = np.where(kind == 1, side, 0.0)
    out = np.empty((cases, paths, steps, 2))
    for step in range(steps):
        redraw = (kind == 0) & (rng.uniform(0, 1, (cases, paths)) < 0.1)
        fraction = np.where(redraw, rng.uniform(-1, 1, (cases, paths)), fraction)
        heading = system.goal_heading(position) + fraction * width
        position = position + dt * system.speed * np.stack([np.cos(heading), np.sin(heading)], -1)
        out[:, :, step] = position
    return out, dt * np.arange(1, steps + 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=512)
    parser.add_argument("--paths", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon", type=float, default=1.5, help="the longest time-to-go to cover (s)")
    parser.add_argument("--model", default="human_robot")
    parser.add_argument("--write", action="store_true", help="store the tolerance in the model's JSON")
    args = parser.parse_args()
    begin = time.perf_counter()
    vf = load_value_function(args.model, expected_scenario="human_robot")
    system = vf.system
    query = vf.with_options(clamp_params=True, outside_states="clamp")
    rng = np.random.default_rng(args.seed)
    params = np.column_stack([rng.uniform(-1.5, 1.5, (args.cases, 2)), rng.uniform(0, 1, args.cases)])
    positions, times = human_paths(system, params, args.paths, args.horizon, rng)
    every = slice(4, None, 5)  # every 50 ms
    positions, times = positions[:, :, every], times[every]
    shape = positions.shape[:3]
    tau = np.broadcast_to(times[None, None, :], shape).reshape(-1)
    beta = np.broadcast_to(params[:, None, None, :], (*shape, 3)).reshape(-1, 3)
    inside = query.value(positions.reshape(-1, 2), beta, horizon=tau).reshape(shape)
    worst = inside.max(axis=1)  # (cases, times)
    tolerance = np.maximum(HEADROOM * np.maximum(worst.max(axis=0), 0.0), 1e-3)
    print(f"{np.prod(shape):,} sampled human positions in {args.cases} cases")
    print("largest V at a position the human reaches by τ (> 0: the model calls it unreachable):")
    for t, value, tol in zip(times, worst.max(axis=0), tolerance, strict=True):
        print(f"  τ = {t:.2f} s: {value:+.4f}  (tolerance {tol:.4f})")
    directions = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = COLLISION_RADIUS * np.stack([np.cos(directions), np.sin(directions)], -1)
    robots = positions[:, :, -1, None, :] + ring  # r from each path's last position, at τ = the last time
    beta_ring = np.broadcast_to(params[:, None, None, :], (*robots.shape[:3], 3)).reshape(-1, 3)
    margin = query.value(robots.reshape(-1, 2), beta_ring, horizon=float(times[-1])) - COLLISION_RADIUS
    print(
        f"V - r at points r from a reachable position at τ = {times[-1]:.2f} s reaches {margin.max():+.3f} "
        f"(the check therefore tests the disc's rings, not V - r)  ({time.perf_counter() - begin:.1f} s)"
    )
    if args.write:
        record = {
            "times": [0.0, *times.round(4).tolist()],
            "tolerance": [0.0, *tolerance.round(4).tolist()],
            "how": (
                f"largest V at sampled reachable human positions, x {HEADROOM} (at least 1e-3): {args.cases} cases "
                f"(seed {args.seed}), {args.paths} paths each (benchmarks/human_robot_path_tolerance.py)"
            ),
        }
        update_metadata(vf.directory, merge=("validation",), validation={"path_tolerance": record})
        print(f"wrote validation.path_tolerance to {vf.directory}")


if __name__ == "__main__":
    main()
