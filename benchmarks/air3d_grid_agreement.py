"""Agreement of the Air3D model with the hj_reachability grid solver, per β.

    python benchmarks/air3d_grid_agreement.py [--model trained_models/air3d] [--write]
    python benchmarks/air3d_grid_agreement.py --backend ray [--address auto] [--workers 5]

Prints IoU (band |V_grid| < 1e-3 left out), false-safe / false-unsafe fractions and MSE of V at
τ = T on x1, x2 ∈ [−1, 1]; ``--write`` stores the table in the model's JSON and the grid's
slices at x3 = π/2 beside it (for the BRT-slice figure). Grid solves are cached under
benchmarks/.cache (each takes minutes on a 2-core CPU). ``--backend ray`` solves the β values not
in the cache as Ray tasks, one per β (:mod:`filters.assurance.backend`): the same table; the
cache, the JSON and the slices are written here, by the driver.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from filters.assurance.backend import add_backend_arguments, backend_from_arguments
from filters.assurance.grid_agreement import AIR3D_BETAS, air3d_grid_agreement, format_table
from filters.model.value_function import load_value_function, update_metadata

SLICE_HEADING = np.pi / 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="air3d")
    parser.add_argument("--grid", type=int, nargs=3, default=(121, 121, 64))
    parser.add_argument("--cache", default=str(Path(__file__).parent / ".cache"))
    parser.add_argument(
        "--betas", type=float, nargs="+", default=AIR3D_BETAS, help="β values (default: the five of the stored table)"
    )
    parser.add_argument("--write", action="store_true", help="store the table in the model's JSON")
    add_backend_arguments(parser)
    args = parser.parse_args()
    backend = backend_from_arguments(parser, args)

    vf = load_value_function(args.model, expected_scenario="air3d")
    start = time.perf_counter()
    with backend:
        rows, solutions = air3d_grid_agreement(
            vf, tuple(args.grid), betas=tuple(args.betas), cache_dir=args.cache, backend=backend, desc="grid solves"
        )
    columns = [
        "beta",
        "iou",
        "iou_all",
        "false_safe",
        "false_unsafe",
        "mse",
        "control_agreement",
        "weighted_control_agreement",
        "grid_volume_fraction",
        "network_volume_fraction",
    ]
    print(f"Air3D model vs hj_reachability grid {tuple(args.grid)} on [-1.5, 1.5]^2, compared on [-1, 1]^2, tau = T")
    print(format_table(rows, columns))
    print(f"({time.perf_counter() - start:.0f} s)")
    if args.write:
        model_dir = vf.directory
        grid = {
            "solver": "hj_reachability, accuracy 'high' (WENO3, TVD-RK3)",
            "grid_shape": list(args.grid),
            "solve_box": [[-1.5, 1.5], [-1.5, 1.5], [-np.pi, np.pi]],
            "compare_box": [[-1, 1], [-1, 1], [-np.pi, np.pi]],
            "band_left_out": 1e-3,
            "rows": rows,
        }
        update_metadata(model_dir, merge=("validation",), validation={"grid": grid})
        first = next(iter(solutions.values()))
        heading_index = int(np.argmin(np.abs(first.coordinates[2] - SLICE_HEADING)))
        np.savez_compressed(
            model_dir / "grid_slices.npz",
            x1=first.coordinates[0],
            x2=first.coordinates[1],
            heading=first.coordinates[2][heading_index],
            betas=np.array(list(solutions)),
            values=np.stack([s.values[-1][:, :, heading_index] for s in solutions.values()]).astype(np.float32),
        )
        print(f"stored in {model_dir}/model.json and {model_dir}/grid_slices.npz")


if __name__ == "__main__":
    main()
