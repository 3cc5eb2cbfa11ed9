"""The tolerance of the human–robot trajectory check, measured against sampled human paths.

    python -m filters.assurance.path_tolerance human_robot [--cases 512] [--paths 64] [--seed 0] [--write]

The trajectory check (``filters.guard.trajectory``) keeps the robot's disc of radius r clear of
the human's tube at every checked step t: V(·; τ = t, β) above the threshold at the robot's
predicted point and on two rings round it. That is sound if every position the human can reach by
t has V(·; t) ≤ tolerance(t). This command measures the tolerance with something the model did not
compute: human paths from the initial disc (:func:`filters.assurance.human_paths.sample_human_paths`,
steered by :class:`~filters.assurance.human_paths.RandomStretches`: headings inside the arc the
model admits, re-centred on the goal at every point, piecewise constant over random stretches, a
third of them held at an edge or the centre of the arc, Euler at 10 ms), for β drawn uniformly
(human positions in [−1.5, 1.5]², beliefs in [0, 1]); V at every 50 ms of each path. The largest V
found at each τ, with a quarter more (and at least 1 mm), is the tolerance; ``--write`` stores it in
the model's JSON (``validation.path_tolerance``), where the filter reads it
(:func:`filters.guard.trajectory.path_tolerance`).

It also prints why the check tests rings rather than V − r at the robot's point alone: V is not a
distance, and across the tube's edge it grows faster than the distance does, so points within r of
a reachable human position get V − r well above zero.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.human_paths import RandomStretches, sample_human_paths
from filters.model.value_function import ValueFunction, update_metadata
from safe_envs.envs.human_robot import COLLISION_RADIUS

__all__ = ["HEADROOM", "PathTolerance", "main", "measure_path_tolerance", "path_tolerance_record", "write_record"]

#: the tolerance is the largest margin found, a quarter more
HEADROOM = 1.25
#: the least tolerance at a checked time (in V's units, m; the record's ``how`` says 1e-3)
FLOOR = 1e-3
#: the sampled paths' Euler step (s), and every how many steps V is read (every 50 ms)
PATH_DT = 0.01
READ_EVERY = 5
#: the command that measures and writes the record (named in its ``how``)
COMMAND = "python -m filters.assurance.path_tolerance human_robot"


@dataclass(frozen=True)
class PathTolerance:
    """What one measurement found."""

    #: the checked times τ (s), every 50 ms
    times: np.ndarray
    #: the largest V at a sampled human position reached by each τ (> 0: the model calls it unreachable)
    largest: np.ndarray
    #: the tolerance at each τ: HEADROOM × max(largest, 0), at least FLOOR
    tolerance: np.ndarray
    #: the largest V − r at the points r from each path's last position, at the last τ
    ring_margin: float
    #: the number of sampled positions, cases (β) and paths per case, and the seed
    positions: int
    cases: int
    paths: int
    seed: int


def measure_path_tolerance(
    vf: ValueFunction, cases: int = 512, paths: int = 64, seed: int = 0, horizon: float = 1.5
) -> PathTolerance:
    """The path tolerance of a human–robot model over ``cases`` random β with ``paths`` sampled
    human paths each, up to the time-to-go ``horizon`` (s); see the module docstring."""
    if vf.scenario != "human_robot":
        raise ValueError(f"the path tolerance is the human-robot trajectory check's; got a {vf.scenario!r} model")
    system = vf.system
    query = vf.with_options(clamp_beta=True, outside_states="clamp")
    rng = np.random.default_rng(seed)
    params = np.column_stack([rng.uniform(-1.5, 1.5, (cases, 2)), rng.uniform(0, 1, cases)])
    positions, times = sample_human_paths(
        system, params, paths, horizon, rng, dt=PATH_DT, steering=RandomStretches(), record_every=READ_EVERY
    )
    shape = positions.shape[:3]
    tau = np.broadcast_to(times[None, None, :], shape).reshape(-1)
    beta = np.broadcast_to(params[:, None, None, :], (*shape, 3)).reshape(-1, 3)
    inside = query.value(positions.reshape(-1, 2), beta, horizon=tau).reshape(shape)
    largest = inside.max(axis=1).max(axis=0)  # over the paths, then the cases
    tolerance = np.maximum(HEADROOM * np.maximum(largest, 0.0), FLOOR)
    directions = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = COLLISION_RADIUS * np.stack([np.cos(directions), np.sin(directions)], -1)
    robots = positions[:, :, -1, None, :] + ring  # r from each path's last position, at τ = the last time
    beta_ring = np.broadcast_to(params[:, None, None, :], (*robots.shape[:3], 3)).reshape(-1, 3)
    margin = query.value(robots.reshape(-1, 2), beta_ring, horizon=float(times[-1])) - COLLISION_RADIUS
    return PathTolerance(times, largest, tolerance, float(margin.max()), int(np.prod(shape)), cases, paths, seed)


def path_tolerance_record(result: PathTolerance) -> dict[str, Any]:
    """``validation.path_tolerance`` of the model's JSON: the times and tolerances (τ = 0 first,
    with tolerance 0), rounded to 4 decimals, and how they were measured."""
    return {
        "times": [0.0, *result.times.round(4).tolist()],
        "tolerance": [0.0, *result.tolerance.round(4).tolist()],
        "how": (
            f"largest V at sampled reachable human positions, x {HEADROOM} (at least 1e-3): {result.cases} "
            f"cases (seed {result.seed}), {result.paths} paths each ({COMMAND})"
        ),
    }


def write_record(vf: ValueFunction, result: PathTolerance) -> None:
    """Store the record in the model's JSON (``validation.path_tolerance``), the rest of ``validation`` kept."""
    update_metadata(vf.directory, merge=("validation",), validation={"path_tolerance": path_tolerance_record(result)})


def report(result: PathTolerance) -> str:
    lines = [
        f"{result.positions:,} sampled human positions in {result.cases} cases",
        "largest V at a position the human reaches by τ (> 0: the model calls it unreachable):",
    ]
    for t, value, tol in zip(result.times, result.largest, result.tolerance, strict=True):
        lines.append(f"  τ = {t:.2f} s: {value:+.4f}  (tolerance {tol:.4f})")
    lines.append(
        f"V - r at points r from a reachable position at τ = {result.times[-1]:.2f} s reaches "
        f"{result.ring_margin:+.3f} (the check therefore tests the disc's rings, not V - r)"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", choices=("human_robot",), help="the scenario whose trajectory check it is")
    parser.add_argument("--cases", type=int, default=512, help="random β (human position, belief)")
    parser.add_argument("--paths", type=int, default=64, help="sampled human paths per β")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon", type=float, default=1.5, help="the longest time-to-go to cover (s)")
    parser.add_argument("--model", default=None, help=MODEL_HELP)
    parser.add_argument("--write", action="store_true", help="store the tolerance in the model's JSON")
    args = parser.parse_args(argv)
    for name in ("cases", "paths"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not (np.isfinite(args.horizon) and args.horizon >= READ_EVERY * PATH_DT):
        parser.error(f"--horizon must be at least {READ_EVERY * PATH_DT:g} s (one checked time), got {args.horizon}")
    begin = time.perf_counter()
    vf = model_from_arguments(parser, args.scenario, args.model)
    result = measure_path_tolerance(vf, args.cases, args.paths, args.seed, args.horizon)
    print(f"{report(result)}  ({time.perf_counter() - begin:.1f} s)")
    if args.write:
        write_record(vf, result)
        print(f"wrote validation.path_tolerance to {vf.directory}")


if __name__ == "__main__":
    main()
