"""Agreement between a learned value function and a grid solver's ground truth.

    python -m filters.assurance.grid_agreement air3d [--grid 121 121 64] [--betas ...] [--cache DIR] [--write]
    python -m filters.assurance.grid_agreement human_robot [--grid 201] [--finer 401] [--write]
    python -m filters.assurance.grid_agreement human_robot --random-cases 20 [--seed 0] [--grid 301]
    python -m filters.assurance.grid_agreement SCENARIO ... --backend ray [--address auto] [--workers N]

The grid solves run on a backend (:func:`filters.assurance.grid_solver.solve_brt_cases`; ``--backend
ray``: one Ray task per case, :mod:`filters.assurance.backend`); the comparisons with the model run
in the driver, so every backend prints the same tables, and only the driver writes the model's JSON
(``validation.grid``, where the model cards read it).

**air3d** (:func:`air3d_grid_agreement`): IoU (band |V_grid| < 1e-3 left out), false-safe /
false-unsafe fractions and MSE of V at τ = T on x1, x2 ∈ [−1, 1], per β, the grid solved on
[−1.5, 1.5]² (the tube reaches in from beyond the edge of [−1, 1]²). ``--write`` also stores the
grid's slices at x3 = π/2 beside the JSON (``grid_slices.npz``, for the BRT-slice figure).
``--cache DIR`` keeps the solves (each takes minutes on a 2-core CPU) and reads them back.

**human_robot** (:func:`human_robot_grid_agreement`): the FRT's ground truth is cheap, for fixed
(human position, belief) a 2D reachability problem. Compares the tube {V < 0} at τ = T (and at
the filter's 1 s look-ahead) on the workspace [−2, 2]², solved on [−2.5, 2.5]² (``--grid 501``
gives the 0.01 m truth, slower). A second table says where the model and the truth disagree
(:func:`frt_disagreement_locations`). At τ = T it also reports how often the model's optimal
heading agrees with the grid's near the tube's boundary (:func:`control_agreement`).
``false_safe`` here is the share of the true tube the model calls unreachable. The grid itself
is checked with something it did not compute: sampled human paths
(:func:`filters.assurance.human_paths.sample_human_paths`, :class:`~filters.assurance.human_paths.Switched`
steering, Euler at 2 ms); every point they visit by τ is reachable, and ``grid_misses`` /
``model_misses`` are the shares of those points that the grid / the model calls unreachable
(V > 0). ``--finer`` (2·grid − 1) also solves every case at half the spacing and reports the
coarse grid and the model against it (whether the truth is finer than the error). The nine cases
of :data:`HUMAN_ROBOT_CASES` are the ones the training recipes were tuned against;
``--random-cases N`` replaces them by N held-out ones (:func:`human_robot_random_cases`) and
reports the worst case of each metric as well.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments, using_backend
from filters.assurance.grid_solver import GridSolution, interpolate_grid, solve_brt_cases
from filters.assurance.human_paths import Switched, sample_human_paths
from filters.model.value_function import ValueFunction, update_metadata


def values_on_grid(vf: ValueFunction, states: np.ndarray, params: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """The network's V at τ = horizon on an array of states (..., n), evaluated in chunks."""
    flat = states.reshape(-1, states.shape[-1])
    out = np.concatenate([vf.value(flat[i : i + chunk], params) for i in range(0, len(flat), chunk)])
    return out.reshape(states.shape[:-1])


def crop_mask(solution: GridSolution, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Boolean mask of the grid points inside the box [low, high] (per dimension)."""
    masks = [(c >= lo - 1e-9) & (c <= hi + 1e-9) for c, lo, hi in zip(solution.coordinates, low, high, strict=True)]
    return np.ix_(*masks)


def compare_sets(network_values: np.ndarray, grid_values: np.ndarray, band: float = 1e-3) -> dict[str, float]:
    """Set agreement of two value arrays on the same points.

    The tube is {V < 0}. ``iou`` leaves out the points where |V_grid| < band, a plateau where
    the grid's sign is numerical noise; ``iou_all`` keeps them. ``false_safe``: share of the
    grid's tube the network calls outside (the dangerous error); ``false_unsafe``: share of
    the grid's outside the network calls inside (the conservative error).
    """
    grid_in, net_in = grid_values < 0, network_values < 0
    decided = np.abs(grid_values) >= band

    def iou(mask: np.ndarray) -> float:
        union = np.sum((grid_in | net_in) & mask)
        return float(np.sum(grid_in & net_in & mask) / union) if union else 1.0

    return {
        "iou": iou(decided),
        "iou_all": iou(np.ones_like(decided)),
        "false_safe": float(np.sum(grid_in & ~net_in & decided) / max(1, np.sum(grid_in & decided))),
        "false_unsafe": float(np.sum(~grid_in & net_in & decided) / max(1, np.sum(~grid_in & decided))),
        "mse": float(np.mean((network_values - grid_values) ** 2)),
        "grid_volume_fraction": float(np.mean(grid_in)),
        "network_volume_fraction": float(np.mean(net_in)),
    }


def compare_with_grid(
    vf: ValueFunction,
    solution: GridSolution,
    region_low: np.ndarray | None = None,
    region_high: np.ndarray | None = None,
    band: float = 1e-3,
) -> dict[str, float]:
    """Compare the network at τ = horizon with a grid solution on a region (default: the state bounds)."""
    low = vf.system.state_low if region_low is None else np.asarray(region_low)
    high = vf.system.state_high if region_high is None else np.asarray(region_high)
    index = crop_mask(solution, low, high)
    states = solution.states()[index]
    grid_values = solution.values[-1][index]
    network_values = values_on_grid(vf, states, solution.params)
    return {**compare_sets(network_values, grid_values, band), **control_agreement(vf, solution, low, high)}


def grid_gradient(solution: GridSolution, time_index: int = -1) -> np.ndarray:
    """∂V/∂x of a grid solution by central differences (periodic dimensions wrap), shape grid + (n,)."""
    values = solution.values[time_index]
    columns = []
    for dim, axis in enumerate(solution.coordinates):
        spacing = axis[1] - axis[0]
        if np.isclose(axis[-1] + spacing - axis[0], 2 * np.pi):
            columns.append((np.roll(values, -1, axis=dim) - np.roll(values, 1, axis=dim)) / (2 * spacing))
        else:
            columns.append(np.gradient(values, spacing, axis=dim))
    return np.stack(columns, axis=-1)


def control_agreement(
    vf: ValueFunction,
    solution: GridSolution,
    region_low: np.ndarray | None = None,
    region_high: np.ndarray | None = None,
    boundary_band: float = 0.05,
    tolerance: float = 0.05,
) -> dict[str, float]:
    """How often the model's optimal control agrees with the grid's near the boundary (|V_grid| < band).

    Both controls come from the same system description, u*(x, ∇V), with the model's ∇V and the
    grid's central differences. They agree where they differ by at most ``tolerance`` of the
    control set's extent: for a bang-bang control that is the sign of the switching function
    Gᵀ∇V, which is what decides the filter's action.

    Where Gᵀ∇V ≈ 0 (a flat stretch of V, as on Air3D's plateau just inside the tube) every control
    is nearly optimal and that sign is noise in both. ``weighted_control_agreement`` therefore
    also reports the share of the best achievable control effect that the model's control
    attains, measured with the grid's gradient: 1 − Σ (c(u_grid) − c(u_model)) / Σ (c(u_grid) −
    min_u c(u)), where c(u) = ±⟨∇V_grid, G u⟩ is the control's part of the Hamiltonian. For a
    scalar bang-bang control this is the sign agreement weighted by |Gᵀ∇V_grid|.
    """
    system = vf.system
    low = system.state_low if region_low is None else np.asarray(region_low)
    high = system.state_high if region_high is None else np.asarray(region_high)
    index = crop_mask(solution, low, high)
    states = solution.states()[index].reshape(-1, system.state_dim)
    grid_values = solution.values[-1][index].reshape(-1)
    near = np.abs(grid_values) < boundary_band
    if not near.any():
        return {"control_agreement": float("nan"), "weighted_control_agreement": float("nan"), "boundary_points": 0}
    states = states[near]
    params = np.broadcast_to(np.asarray(solution.params, dtype=np.float64), (len(states), system.param_dim))
    gradient = grid_gradient(solution)[index].reshape(-1, system.state_dim)[near]
    grid_control = np.asarray(system.optimal_control(states, gradient, params), dtype=np.float64)
    network_control = np.concatenate(
        [vf.optimal_control(states[i : i + 65_536], params[i : i + 65_536]) for i in range(0, len(states), 65_536)]
    )
    extent = np.max(np.abs(np.asarray(system.control_set.candidates(gradient[:1], states[:1], params[:1]))))
    agree = np.all(np.abs(grid_control - network_control) <= tolerance * max(extent, 1e-12), axis=1)
    direction = system.game_sign * np.asarray(system.control_effect(states, gradient, params), dtype=np.float64)
    best = np.asarray(system.control_set.support(direction, states, params), dtype=np.float64)  # c(u_grid)
    worst = -np.asarray(system.control_set.support(-direction, states, params), dtype=np.float64)
    lost = np.clip(best - np.sum(direction * network_control, axis=-1), 0.0, None)
    attainable = np.sum(best - worst)
    weighted = 1.0 - lost.sum() / attainable if attainable > 0 else float("nan")
    return {
        "control_agreement": float(agree.mean()),
        "weighted_control_agreement": float(weighted),
        "boundary_points": int(near.sum()),
    }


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


def format_table(rows: list[dict[str, float]], columns: list[str]) -> str:
    """A fixed-width text table."""
    header = " | ".join(f"{c:>12}" for c in columns)
    lines = [header, "-" * len(header)]
    for row in rows:
        lines.append(" | ".join(f"{row[c]:>12.4g}" for c in columns))
    return "\n".join(lines)


def frt_disagreement_locations(
    system: Any, params: Any, states: np.ndarray, truth: np.ndarray, model: np.ndarray, near_goal_radius: float = 0.3
) -> dict[str, float]:
    """Where a human-FRT model and the truth (values on the same ``states``) disagree, in the
    frame of the human's walk. For the missed cells (truly reachable, V_model > 0) and the extra
    cells (V_model ≤ 0, truly unreachable): the median |angle| off the human's bearing to its goal
    (deg), the median distance from the human, the share within ``near_goal_radius`` of the goal
    (where the arc's centre turns fastest) and the median |V_model − V_grid| (the error's depth,
    in metres of the FRT's distance). ``tube_near_goal``: the true tube's own share near the goal."""
    human, goal = np.asarray(params[:2], float), np.asarray(system.goal, float)
    bearing = np.arctan2(goal[1] - human[1], goal[0] - human[0])
    offset = states - human
    angle = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(offset[:, 1], offset[:, 0]) - bearing)))))
    from_human = np.linalg.norm(offset, axis=1)
    near_goal = np.linalg.norm(states - goal, axis=1) < near_goal_radius
    tube = truth < 0
    out = {}
    for name, cells in (("missed", tube & (model > 0)), ("extra", ~tube & (model <= 0))):
        some = bool(cells.any())
        for key, values in (("angle", angle), ("from_human", from_human), ("depth", np.abs(model - truth))):
            out[f"{name}_{key}"] = float(np.median(values[cells])) if some else float("nan")
        out[f"{name}_near_goal"] = float(np.mean(near_goal[cells])) if some else float("nan")
    out["tube_near_goal"] = float(np.mean(near_goal[tube])) if tube.any() else float("nan")
    return out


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


# ----- the human-robot FRT ---------------------------------------------------------------------
#: (human x, human y, belief): the confident end (b = 1) at several positions, where the tube is
#: narrowest and its leading edge hardest, and the wide end; the cases the training recipes were tuned against
HUMAN_ROBOT_CASES = (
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
#: the time-to-go compared: the filter's 1 s look-ahead and the horizon
HUMAN_ROBOT_TIMES = (1.0, 1.5)
#: the random cases' confident half: the arc's step in w(b) and its narrow end
HARD_BELIEFS = (0.85, 1.0)
#: m: the disc round the human's goal where the predicted arc's centre turns fast
NEAR_GOAL = 0.3
#: the sampled human paths that check the grid, per case and τ, and their Euler step (s)
REACHABLE_PATHS = 4000
REACHABLE_DT = 0.002
#: the box the human-robot grids are solved on
HUMAN_ROBOT_SOLVE_LOW, HUMAN_ROBOT_SOLVE_HIGH = (-2.5, -2.5), (2.5, 2.5)
#: the columns of the human-robot agreement table
HUMAN_ROBOT_COLUMNS = [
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


def sampled_reachable_points(system: Any, params: Any, tau: float, rng: np.random.Generator) -> np.ndarray:
    """Points (M, 2) in the model's workspace that :data:`REACHABLE_PATHS` sampled human paths
    from the initial disc (:class:`~filters.assurance.human_paths.Switched` steering: a third hold
    an arc edge or its centre, the others redraw every 0.1 s; Euler at :data:`REACHABLE_DT`) visit
    within ``tau``: the start and every 20 ms, time by time."""
    positions, _ = sample_human_paths(
        system,
        np.asarray(params, dtype=np.float64)[None],
        REACHABLE_PATHS,
        tau,
        rng,
        dt=REACHABLE_DT,
        steering=Switched(every_s=0.1),
        record_every=10,
        include_start=True,
    )
    points = positions[0].transpose(1, 0, 2).reshape(-1, 2)
    inside = np.all(np.abs(points) <= 2.0, axis=1)  # the model's workspace
    return points[inside]


def human_robot_random_cases(count: int, seed: int) -> list[tuple[float, float, float]]:
    """Held-out (human x, human y, belief) cases: positions uniform in [−1.5, 1.5]², beliefs
    uniform in :data:`HARD_BELIEFS` for the first half and in [0, 1] for the rest (rounded to 3 decimals)."""
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-1.5, 1.5, (count, 2))
    hard = np.arange(count) < (count + 1) // 2
    beliefs = np.where(hard, rng.uniform(*HARD_BELIEFS, count), rng.uniform(0.0, 1.0, count))
    rows = np.round(np.column_stack([positions, beliefs]), 3)
    return [(float(x), float(y), float(b)) for x, y, b in rows]


def _case_columns(params: Sequence[float], tau: float) -> dict[str, float]:
    return {"human_x": params[0], "human_y": params[1], "belief": params[2], "tau": tau}


def _against_finer(
    vf: ValueFunction, params: Sequence[float], coarse: GridSolution, coarse_index: Any, fine: GridSolution
) -> list[dict[str, float]]:
    """The coarse truth (cropped by ``coarse_index``) and the model, each against ``fine``, the
    grid with half the spacing, per τ."""
    fine_index = crop_mask(fine, vf.system.state_low, vf.system.state_high)
    fine_states = fine.states()[fine_index].reshape(-1, 2)
    rows = []
    for k, tau in enumerate(HUMAN_ROBOT_TIMES, start=1):
        truth_on_coarse = fine.values[k][::2, ::2][coarse_index]
        grid = compare_sets(coarse.values[k][coarse_index], truth_on_coarse)
        model = compare_sets(vf.value(fine_states, params, horizon=tau), fine.values[k][fine_index].reshape(-1))
        rows.append(
            {
                **_case_columns(params, tau),
                "grid_iou": grid["iou"],
                "grid_false_safe": grid["false_safe"],
                "model_iou": model["iou"],
                "model_false_safe": model["false_safe"],
            }
        )
    return rows


@dataclass
class HumanRobotAgreement:
    """The tables of :func:`human_robot_grid_agreement`, one row per (case, τ)."""

    #: the agreement (:data:`HUMAN_ROBOT_COLUMNS` and the rest of :func:`compare_sets`)
    rows: list[dict[str, float]]
    #: where the model and the truth disagree (:func:`frt_disagreement_locations`)
    where: list[dict[str, float]]
    #: the coarse grid and the model against the finer grid (empty without ``finer``)
    finer: list[dict[str, float]] = field(default_factory=list)


def human_robot_grid_agreement(
    vf: ValueFunction,
    cases: Sequence[Sequence[float]] = HUMAN_ROBOT_CASES,
    grid: int = 201,
    finer: int | None = None,
    backend: str | Backend | None = None,
    address: str | None = None,
) -> HumanRobotAgreement:
    """A human-robot FRT model against a ``grid``² solve per case (human x, human y, belief), at
    each τ of :data:`HUMAN_ROBOT_TIMES` (see the module docstring); with ``finer`` (2·grid − 1)
    also against a solve at half the spacing. The grid solves run on ``backend`` (``"serial"``,
    ``"ray"`` with ``address``, or a backend object); the comparisons run here."""
    if finer is not None and finer != 2 * grid - 1:
        raise ValueError(f"finer must be 2·grid − 1 = {2 * grid - 1}, so that its every other point is the grid's")
    system = vf.system
    times = np.array([0.0, *HUMAN_ROBOT_TIMES])
    box = (HUMAN_ROBOT_SOLVE_LOW, HUMAN_ROBOT_SOLVE_HIGH)
    with using_backend(backend, address) as runner:
        solutions = solve_brt_cases(system, cases, (grid,) * 2, *box, times, backend=runner, desc="grid solves")
        fine_solutions: list[GridSolution | None] = [None] * len(cases)
        if finer is not None:
            fine_solutions = solve_brt_cases(
                system, cases, (finer,) * 2, *box, times, backend=runner, desc="finer grids"
            )
    result = HumanRobotAgreement([], [])
    for params, solution, fine in zip(cases, solutions, fine_solutions, strict=True):
        index = crop_mask(solution, system.state_low, system.state_high)
        states = solution.states()[index]
        for k, tau in enumerate(HUMAN_ROBOT_TIMES, start=1):
            flat = states.reshape(-1, 2)
            network = vf.value(flat, params, horizon=tau).reshape(states.shape[:-1])
            truth = solution.values[k][index]
            metrics = compare_sets(network, truth)
            where = frt_disagreement_locations(system, params, flat, truth.reshape(-1), network.reshape(-1), NEAR_GOAL)
            result.where.append({**_case_columns(params, tau), **where})
            points = sampled_reachable_points(system, params, tau, np.random.default_rng(k))
            metrics["grid_misses"] = float(np.mean(interpolate_grid(solution, points, k) > 0))
            metrics["model_misses"] = float(np.mean(vf.value(points, params, horizon=tau) > 0))
            if np.isclose(tau, vf.horizon):
                metrics.update(control_agreement(vf, solution, system.state_low, system.state_high))
            else:
                metrics.update(
                    control_agreement=float("nan"), weighted_control_agreement=float("nan"), boundary_points=0
                )
            result.rows.append({**_case_columns(params, tau), **metrics})
        if fine is not None:
            result.finer.extend(_against_finer(vf, params, solution, index, fine))
    return result


def human_robot_grid_record(rows: list[dict[str, float]], grid: int) -> dict[str, Any]:
    """``validation.grid`` of a human-robot model's JSON: the solver, the grid, the box and the rows."""
    return {
        "solver": "hj_reachability, accuracy 'high'",
        "grid_shape": [int(grid), int(grid)],
        "solve_box": [[low, high] for low, high in zip(HUMAN_ROBOT_SOLVE_LOW, HUMAN_ROBOT_SOLVE_HIGH, strict=True)],
        "rows": rows,
    }


def human_robot_report(agreement: HumanRobotAgreement, grid: int, finer: int | None, held_out: bool) -> str:
    """The tables the command prints (the worst held-out cases too, with ``held_out``)."""
    rows = agreement.rows
    lines = [
        f"human_robot FRT model vs hj_reachability {grid}x{grid} grid, workspace [-2, 2]^2",
        format_table(rows, HUMAN_ROBOT_COLUMNS),
        "\nwhere they disagree: missed (truly reachable, called unreachable) and extra cells; median |angle| off"
        f" the human's bearing to its goal (deg), median distance from the human (m), share within {NEAR_GOAL} m"
        " of the goal (tube_near_goal: the tube's own share), median |V_model − V_grid|",
        format_table(agreement.where, list(agreement.where[0])),
    ]
    if held_out:
        for tau in HUMAN_ROBOT_TIMES:
            at = [row for row in rows if row["tau"] == tau]
            worst_iou = min(at, key=lambda row: row["iou"])
            worst_missed = max(at, key=lambda row: row["false_safe"])
            lines.append(
                f"τ = {tau} s, {len(at)} held-out cases: lowest IoU {worst_iou['iou']:.3f} at"
                f" {worst_iou['human_x'], worst_iou['human_y'], worst_iou['belief']};"
                f" most of the true tube called unreachable {worst_missed['false_safe']:.2%} at"
                f" {worst_missed['human_x'], worst_missed['human_y'], worst_missed['belief']};"
                f" cases meeting IoU ≥ 0.95 and ≤ 1 % missed: "
                f"{sum(row['iou'] >= 0.95 and row['false_safe'] <= 0.01 for row in at)} of {len(at)}"
            )
    if agreement.finer:
        lines.append(f"\nthe {grid}-point grid and the model against a {finer}-point grid (the same box)")
        lines.append(format_table(agreement.finer, list(agreement.finer[0])))
    return "\n".join(lines)


# ----- the command -----------------------------------------------------------------------------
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m filters.assurance.grid_agreement",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    scenarios = parser.add_subparsers(dest="scenario", required=True, metavar="{air3d,human_robot}")
    described = {"description": __doc__, "formatter_class": argparse.RawDescriptionHelpFormatter}
    air3d = scenarios.add_parser("air3d", help="the Air3D model, per β", **described)
    air3d.add_argument("--grid", type=int, nargs=3, default=(121, 121, 64))
    air3d.add_argument(
        "--betas", type=float, nargs="+", default=AIR3D_BETAS, help="β values (default: the five of the stored table)"
    )
    air3d.add_argument("--cache", default=None, help="a folder that keeps the grid solves (default: none)")
    human = scenarios.add_parser(
        "human_robot", help="the human-robot FRT model, per (human position, belief)", **described
    )
    human.add_argument("--grid", type=int, default=201)
    human.add_argument(
        "--finer",
        type=int,
        default=None,
        help="also solve at this resolution (2·grid − 1, e.g. 1001) and report how far the truth itself moves",
    )
    human.add_argument("--random-cases", type=int, default=0, help="N held-out random cases instead of the nine")
    human.add_argument("--seed", type=int, default=0, help="seed of --random-cases")
    for sub in (air3d, human):
        sub.add_argument("--model", default=None, help=MODEL_HELP)
        sub.add_argument("--write", action="store_true", help="store the table in the model's JSON (validation.grid)")
        add_backend_arguments(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.scenario == "human_robot":
        if args.random_cases < 0:
            parser.error(f"--random-cases must be ≥ 0, got {args.random_cases}")
        if args.random_cases and args.write:
            parser.error("--write stores the nine fixed cases; run --random-cases without it")
        if args.finer is not None and args.finer != 2 * args.grid - 1:
            parser.error(
                f"--finer must be 2·grid − 1 = {2 * args.grid - 1}, so that its every other point is the grid's"
            )
    backend = backend_from_arguments(parser, args)
    vf = model_from_arguments(parser, args.scenario, args.model)
    if args.scenario == "air3d":
        start = time.perf_counter()
        with backend:
            rows, solutions = air3d_grid_agreement(
                vf, tuple(args.grid), betas=tuple(args.betas), cache_dir=args.cache, backend=backend, desc="grid solves"
            )
        print(
            f"Air3D model vs hj_reachability grid {tuple(args.grid)} on [-1.5, 1.5]^2, compared on [-1, 1]^2, tau = T"
        )
        print(format_table(rows, AIR3D_COLUMNS))
        print(f"({time.perf_counter() - start:.0f} s)")
        if args.write:
            update_metadata(
                vf.directory, merge=("validation",), validation={"grid": air3d_grid_record(rows, args.grid)}
            )
            slices = write_air3d_grid_slices(vf.directory, solutions)
            print(f"stored in {vf.directory}/model.json and {slices}")
        return
    cases = human_robot_random_cases(args.random_cases, args.seed) if args.random_cases else HUMAN_ROBOT_CASES
    with backend:
        agreement = human_robot_grid_agreement(vf, cases, args.grid, args.finer, backend=backend)
    print(human_robot_report(agreement, args.grid, args.finer, held_out=bool(args.random_cases)))
    if args.write:
        record = human_robot_grid_record(agreement.rows, args.grid)
        update_metadata(vf.directory, merge=("validation",), validation={"grid": record})
        print(f"stored in {vf.directory}/model.json")


if __name__ == "__main__":
    main()
