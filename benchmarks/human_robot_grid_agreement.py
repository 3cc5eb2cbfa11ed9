"""Agreement of the human–robot FRT model with a 2D grid solve per parameter value.

    python benchmarks/human_robot_grid_agreement.py [--model human_robot] [--grid 201] [--write]
    python benchmarks/human_robot_grid_agreement.py --random-cases 20 [--seed 0] [--grid 301]
    python benchmarks/human_robot_grid_agreement.py --random-cases 20 --backend ray [--address auto]

The FRT's ground truth is cheap: for fixed (human position, belief) it is a 2D reachability
problem. Compares the tube {V < 0} at τ = T (and at the filter's 1 s look-ahead) on the
workspace [−2, 2]², solved on [−2.5, 2.5]². ``--grid 501`` gives the 0.01 m truth (slower).
A second table says where the model and the truth disagree (angle off the human's bearing to its
goal, distance from the human, share near the goal, depth). At τ = T it also reports how often
the model's optimal heading agrees with the grid's near the tube's boundary (|V_grid| < 0.05;
within 5 % of the speed, ``filters.assurance.grid_agreement.control_agreement``).
``false_safe`` here is the share of the true tube the model calls unreachable.

The grid itself is checked with something it did not compute: forward human trajectories from
the initial disc, with headings drawn inside the predicted arc (piecewise constant, a third of
them held at an edge or the centre of the arc, so the tube's front and flanks are reached), Euler
at dt = 2 ms. Every point they visit by τ is reachable; ``grid_misses`` / ``model_misses`` are the
shares of those points that the grid / the model calls unreachable (V > 0). ``--finer 1001``
also solves every case at half the spacing and reports the coarse grid and the model against it
(whether the truth is finer than the error; about 2 minutes per case).

The nine cases below are the ones the training recipes were tuned against. ``--random-cases N``
replaces them by N cases none of them was chosen for: human positions uniform in [−1.5, 1.5]²
and beliefs uniform in [0.85, 1] (the confident end, where the tube is hardest) for the first
half, in [0, 1] for the rest; it reports the worst case of each metric as well.

``--backend ray`` solves the grids (and the ``--finer`` ones) as Ray tasks, one per case
(:mod:`filters.assurance.backend`); the model is compared with them here, so the tables are the
serial run's, and only this process writes the model's JSON.
"""

from __future__ import annotations

import argparse

import numpy as np

from filters.assurance.backend import add_backend_arguments, backend_from_arguments
from filters.assurance.grid_agreement import (
    compare_sets,
    control_agreement,
    crop_mask,
    format_table,
    frt_disagreement_locations,
)
from filters.assurance.grid_solver import GridSolution, interpolate_grid, solve_brt_cases
from filters.model.value_function import load_value_function, update_metadata

# (human x, human y, belief): the confident end (b = 1) at several positions, where the tube is
# narrowest and its leading edge hardest, and the wide end
PARAMS = (
    (-1.0, 0.0, 1.0),
    (0.5, -0.5, 1.0),
    (-1.5, 1.0, 1.0),
    (1.0, 0.5, 1.0),
    (-1.0, 0.0, 0.9),
    (0.5, -0.5, 0.9),
    (-1.0, 0.0, 0.5),
    (-1.0, 0.0, 0.0),
    (1.2, 1.0, 0.2),
)
TIMES = (1.0, 1.5)
HARD_BELIEFS = (0.85, 1.0)  # the random cases' confident half: the arc's step in w(b) and its narrow end
NEAR_GOAL = 0.3  # m: the disc round the human's goal where the predicted arc's centre turns fast
TRAJECTORIES = 4000
DT = 0.002
SOLVE_LOW, SOLVE_HIGH = (-2.5, -2.5), (2.5, 2.5)  # the box the grids are solved on


def sampled_reachable_points(system, params, tau: float, rng: np.random.Generator) -> np.ndarray:
    """Points (M, 2) that forward human trajectories from the initial disc visit within ``tau``."""
    count = TRAJECTORIES
    angle, radius = rng.uniform(-np.pi, np.pi, count), system.initial_radius * np.sqrt(rng.uniform(0, 1, count))
    position = np.asarray(params[:2], float) + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    fixed = rng.choice([-1.0, 0.0, 1.0], count)
    held = rng.uniform(0, 1, count) < 1 / 3  # a third hold an arc edge or its centre throughout
    param_rows = np.broadcast_to(np.asarray(params, float), (count, 3))
    steps, switch_every = round(tau / DT), round(0.1 / DT)
    visited = [position.copy()]
    for step in range(steps):
        if step % switch_every == 0:
            fraction = np.where(held, fixed, rng.uniform(-1, 1, count))
        heading = system.goal_heading(position) + fraction * system.heading_half_width(position, param_rows)
        position = position + DT * system.speed * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        if (step + 1) % 10 == 0:
            visited.append(position.copy())
    points = np.concatenate(visited)
    inside = np.all(np.abs(points) <= 2.0, axis=1)  # the model's workspace
    return points[inside]


def _against_finer(vf, params, coarse, coarse_index, fine: GridSolution) -> list[dict[str, float]]:
    """The coarse truth (cropped by ``coarse_index``) and the model, each against ``fine``, the
    grid with half the spacing, per τ."""
    fine_index = crop_mask(fine, vf.system.state_low, vf.system.state_high)
    fine_states = fine.states()[fine_index].reshape(-1, 2)
    rows = []
    for k, tau in enumerate(TIMES, start=1):
        truth_on_coarse = fine.values[k][::2, ::2][coarse_index]
        grid = compare_sets(coarse.values[k][coarse_index], truth_on_coarse)
        model = compare_sets(vf.value(fine_states, params, horizon=tau), fine.values[k][fine_index].reshape(-1))
        rows.append(
            {
                "human_x": params[0],
                "human_y": params[1],
                "belief": params[2],
                "tau": tau,
                "grid_iou": grid["iou"],
                "grid_false_safe": grid["false_safe"],
                "model_iou": model["iou"],
                "model_false_safe": model["false_safe"],
            }
        )
    return rows


def random_cases(count: int, seed: int) -> list[tuple[float, float, float]]:
    """Held-out (human x, human y, belief) cases: positions uniform in [−1.5, 1.5]², beliefs
    uniform in ``HARD_BELIEFS`` for the first half and in [0, 1] for the rest."""
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-1.5, 1.5, (count, 2))
    hard = np.arange(count) < (count + 1) // 2
    beliefs = np.where(hard, rng.uniform(*HARD_BELIEFS, count), rng.uniform(0.0, 1.0, count))
    rows = np.round(np.column_stack([positions, beliefs]), 3)
    return [(float(x), float(y), float(b)) for x, y, b in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="human_robot")
    parser.add_argument("--grid", type=int, default=201)
    parser.add_argument("--write", action="store_true")
    parser.add_argument(
        "--finer",
        type=int,
        default=None,
        help="also solve at this resolution (2·grid − 1, e.g. 1001) and report how far the truth itself moves",
    )
    parser.add_argument("--random-cases", type=int, default=0, help="N held-out random cases instead of the nine")
    parser.add_argument("--seed", type=int, default=0, help="seed of --random-cases")
    add_backend_arguments(parser)
    args = parser.parse_args()
    if args.random_cases < 0:
        parser.error(f"--random-cases must be ≥ 0, got {args.random_cases}")
    if args.random_cases and args.write:
        parser.error("--write stores the nine fixed cases; run --random-cases without it")
    if args.finer is not None and args.finer != 2 * args.grid - 1:
        parser.error(f"--finer must be 2·grid − 1 = {2 * args.grid - 1}, so that its every other point is the grid's")
    backend = backend_from_arguments(parser, args)
    vf = load_value_function(args.model, expected_scenario="human_robot")
    rows, finer_rows, where_rows = [], [], []
    cases = random_cases(args.random_cases, args.seed) if args.random_cases else PARAMS
    times = np.array([0.0, *TIMES])
    with backend:
        solutions = solve_brt_cases(
            vf.system, cases, (args.grid,) * 2, SOLVE_LOW, SOLVE_HIGH, times, backend=backend, desc="grid solves"
        )
        fine_solutions = [None] * len(cases)
        if args.finer is not None:
            fine_solutions = solve_brt_cases(
                vf.system, cases, (args.finer,) * 2, SOLVE_LOW, SOLVE_HIGH, times, backend=backend, desc="finer grids"
            )
    for params, solution, fine in zip(cases, solutions, fine_solutions, strict=True):
        index = crop_mask(solution, vf.system.state_low, vf.system.state_high)
        states = solution.states()[index]
        for k, tau in enumerate(TIMES, start=1):
            flat = states.reshape(-1, 2)
            network = vf.value(flat, params, horizon=tau).reshape(states.shape[:-1])
            truth = solution.values[k][index]
            metrics = compare_sets(network, truth)
            where = frt_disagreement_locations(
                vf.system, params, flat, truth.reshape(-1), network.reshape(-1), NEAR_GOAL
            )
            where_rows.append({"human_x": params[0], "human_y": params[1], "belief": params[2], "tau": tau, **where})
            points = sampled_reachable_points(vf.system, params, tau, np.random.default_rng(k))
            metrics["grid_misses"] = float(np.mean(interpolate_grid(solution, points, k) > 0))
            metrics["model_misses"] = float(np.mean(vf.value(points, params, horizon=tau) > 0))
            if np.isclose(tau, vf.horizon):
                metrics.update(control_agreement(vf, solution, vf.system.state_low, vf.system.state_high))
            else:
                metrics.update(
                    control_agreement=float("nan"), weighted_control_agreement=float("nan"), boundary_points=0
                )
            rows.append({"human_x": params[0], "human_y": params[1], "belief": params[2], "tau": tau, **metrics})
        if fine is not None:
            finer_rows.extend(_against_finer(vf, params, solution, index, fine))
    columns = [
        "human_x",
        "human_y",
        "belief",
        "tau",
        "iou",
        "false_safe",
        "false_unsafe",
        "mse",
        "grid_volume_fraction",
        "network_volume_fraction",
        "control_agreement",
        "weighted_control_agreement",
        "grid_misses",
        "model_misses",
    ]
    print(f"human_robot FRT model vs hj_reachability {args.grid}x{args.grid} grid, workspace [-2, 2]^2")
    print(format_table(rows, columns))
    print(
        "\nwhere they disagree: missed (truly reachable, called unreachable) and extra cells; median |angle| off"
        f" the human's bearing to its goal (deg), median distance from the human (m), share within {NEAR_GOAL} m"
        " of the goal (tube_near_goal: the tube's own share), median |V_model − V_grid|"
    )
    print(format_table(where_rows, list(where_rows[0])))
    if args.random_cases:
        for tau in TIMES:
            at = [row for row in rows if row["tau"] == tau]
            worst_iou = min(at, key=lambda row: row["iou"])
            worst_missed = max(at, key=lambda row: row["false_safe"])
            print(
                f"τ = {tau} s, {len(at)} held-out cases: lowest IoU {worst_iou['iou']:.3f} at"
                f" {worst_iou['human_x'], worst_iou['human_y'], worst_iou['belief']};"
                f" most of the true tube called unreachable {worst_missed['false_safe']:.2%} at"
                f" {worst_missed['human_x'], worst_missed['human_y'], worst_missed['belief']};"
                f" cases meeting IoU ≥ 0.95 and ≤ 1 % missed: "
                f"{sum(row['iou'] >= 0.95 and row['false_safe'] <= 0.01 for row in at)} of {len(at)}"
            )
    if finer_rows:
        print(f"\nthe {args.grid}-point grid and the model against a {args.finer}-point grid (the same box)")
        print(format_table(finer_rows, list(finer_rows[0])))
    if args.write:
        grid = {
            "solver": "hj_reachability, accuracy 'high'",
            "grid_shape": [args.grid, args.grid],
            "solve_box": [[-2.5, 2.5], [-2.5, 2.5]],
            "rows": rows,
        }
        update_metadata(vf.directory, merge=("validation",), validation={"grid": grid})
        print(f"stored in {vf.directory}/model.json")


if __name__ == "__main__":
    main()
