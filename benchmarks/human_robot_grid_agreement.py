"""Agreement of the human–robot FRT model with a 2D grid solve per parameter value.

    python benchmarks/human_robot_grid_agreement.py [--model human_robot] [--grid 201] [--write]

The FRT's ground truth is cheap: for fixed (human position, belief) it is a 2D reachability
problem. Compares the tube {V < 0} at τ = T (and at the filter's 1 s look-ahead) on the
workspace [−2, 2]², solved on [−2.5, 2.5]². ``--grid 501`` gives the 0.01 m truth (slower).
At τ = T it also reports how often the model's optimal heading agrees with the grid's near the
tube's boundary (|V_grid| < 0.05; within 5 % of the speed, ``filters.validation.control_agreement``).
``false_safe`` here is the share of the true tube the model calls unreachable.
"""

from __future__ import annotations

import argparse

import numpy as np

from filters.grid_solver import solve_brt_on_grid
from filters.validation import compare_sets, control_agreement, crop_mask, format_table
from filters.value_function import load_value_function, update_metadata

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="human_robot")
    parser.add_argument("--grid", type=int, default=201)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="human_robot")
    rows = []
    for params in PARAMS:
        solution = solve_brt_on_grid(
            vf.system, params, (args.grid, args.grid), [-2.5, -2.5], [2.5, 2.5], times=np.array([0.0, *TIMES])
        )
        index = crop_mask(solution, vf.system.state_low, vf.system.state_high)
        states = solution.states()[index]
        for k, tau in enumerate(TIMES, start=1):
            flat = states.reshape(-1, 2)
            network = vf.value(flat, params, horizon=tau).reshape(states.shape[:-1])
            metrics = compare_sets(network, solution.values[k][index])
            if np.isclose(tau, vf.horizon):
                metrics.update(control_agreement(vf, solution, vf.system.state_low, vf.system.state_high))
            else:
                metrics.update(control_agreement=float("nan"), boundary_points=0)
            rows.append({"human_x": params[0], "human_y": params[1], "belief": params[2], "tau": tau, **metrics})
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
    ]
    print(f"human_robot FRT model vs hj_reachability {args.grid}x{args.grid} grid, workspace [-2, 2]^2")
    print(format_table(rows, columns))
    if args.write:
        validation = dict(vf.metadata.get("validation", {}))
        validation["grid"] = {
            "solver": "hj_reachability, accuracy 'high'",
            "grid_shape": [args.grid, args.grid],
            "solve_box": [[-2.5, 2.5], [-2.5, 2.5]],
            "rows": rows,
        }
        update_metadata(vf.directory, validation=validation)
        print(f"stored in {vf.directory}/model.json")


if __name__ == "__main__":
    main()
