"""The Air3D model against hj_reachability (:mod:`filters.assurance.grid_agreement` says what is
compared): per β, the tube at τ = T on x1, x2 ∈ [−1, 1], the grid solved on a larger box; the
record it writes into the model's JSON and the grid's slices beside it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from filters.assurance.backend import Backend
from filters.assurance.grid_comparison import compare_with_grid
from filters.assurance.grid_solver import GridSolution, solve_brt_cases
from filters.model.value_function import ValueFunction

__all__ = [
    "AIR3D_BETAS",
    "AIR3D_COLUMNS",
    "AIR3D_SLICE_HEADING",
    "AIR3D_SOLVE_BOX",
    "air3d_grid_agreement",
    "air3d_grid_record",
    "write_air3d_grid_slices",
]

# The Air3D check of the foundation issue: these β, the tube at τ = T on x1, x2 ∈ [−1, 1],
# solved on a larger box (the tube reaches in from beyond the edge of [−1, 1]²).
AIR3D_BETAS = (-1.5, -0.75, 0.0, 0.75, 1.5)
AIR3D_SOLVE_BOX = (1.5, 1.5)


def air3d_grid_agreement(
    vf: ValueFunction,
    grid_shape: tuple[int, int, int] = (121, 121, 64),
    betas: tuple[float, ...] = AIR3D_BETAS,
    cache_dir: str | None = None,
    band: float = 1e-3,
    backend: str | Backend | None = None,
    address: str | None = None,
    desc: str | None = None,
) -> tuple[list[dict[str, float]], dict[float, GridSolution]]:
    """Per-β agreement of an Air3D model with hj_reachability; also returns the grid solutions.

    The grid solves (one per β) run on ``backend`` (``"serial"``, ``"ray"`` with ``address``, or a
    backend object: :func:`filters.assurance.grid_solver.solve_brt_cases`); the model is compared
    with each in this process, so every backend gives the same rows.
    """
    low = np.array([-AIR3D_SOLVE_BOX[0], -AIR3D_SOLVE_BOX[1], -np.pi])
    high = np.array([AIR3D_SOLVE_BOX[0], AIR3D_SOLVE_BOX[1], np.pi])
    cases = [[beta] for beta in betas]
    solved = solve_brt_cases(
        vf.system, cases, grid_shape, low, high, cache_dir=cache_dir, backend=backend, address=address, desc=desc
    )
    solutions = dict(zip(betas, solved, strict=True))
    rows = [{"beta": beta, **compare_with_grid(vf, solutions[beta], band=band)} for beta in betas]
    return rows, solutions


def air3d_grid_record(rows: list[dict[str, float]], grid_shape: Sequence[int]) -> dict[str, Any]:
    """``validation.grid`` of an Air3D model's JSON: the solver, the boxes and the per-β rows."""
    return {
        "solver": "hj_reachability, accuracy 'high' (WENO3, TVD-RK3)",
        "grid_shape": [int(points) for points in grid_shape],
        "solve_box": [
            [-AIR3D_SOLVE_BOX[0], AIR3D_SOLVE_BOX[0]],
            [-AIR3D_SOLVE_BOX[1], AIR3D_SOLVE_BOX[1]],
            [-np.pi, np.pi],
        ],
        "compare_box": [[-1, 1], [-1, 1], [-np.pi, np.pi]],
        "band_left_out": 1e-3,
        "rows": rows,
    }


#: the heading of the Air3D slices stored beside the model (the BRT-slice figure)
AIR3D_SLICE_HEADING = np.pi / 2


def write_air3d_grid_slices(directory: str | Path, solutions: dict[float, GridSolution]) -> Path:
    """The grid's tubes at τ = T, sliced at x3 = :data:`AIR3D_SLICE_HEADING`, per β, into
    ``grid_slices.npz`` in the model's folder; returns its path."""
    first = next(iter(solutions.values()))
    heading_index = int(np.argmin(np.abs(first.coordinates[2] - AIR3D_SLICE_HEADING)))
    path = Path(directory) / "grid_slices.npz"
    np.savez_compressed(
        path,
        x1=first.coordinates[0],
        x2=first.coordinates[1],
        heading=first.coordinates[2][heading_index],
        betas=np.array(list(solutions)),
        values=np.stack([s.values[-1][:, :, heading_index] for s in solutions.values()]).astype(np.float32),
    )
    return path


#: the columns of the Air3D agreement table
AIR3D_COLUMNS = [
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
