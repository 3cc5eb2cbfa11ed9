"""The human–robot FRT model against hj_reachability (:mod:`filters.assurance.grid_agreement` says
what is compared): per (human x, human y, belief) case and τ, the tube's agreement, where the model
and the truth disagree, sampled human paths that check the grid, and the finer grid that checks
the truth itself; the record it writes and the report it prints."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from filters.assurance.backend import Backend, using_backend
from filters.assurance.grid_comparison import compare_sets, control_agreement, crop_mask, format_table
from filters.assurance.grid_solver import GridSolution, interpolate_grid, solve_brt_cases
from filters.assurance.human_paths import Switched, sample_human_paths
from filters.model.value_function import ValueFunction

__all__ = [
    "HARD_BELIEFS",
    "HUMAN_ROBOT_CASES",
    "HUMAN_ROBOT_COLUMNS",
    "HUMAN_ROBOT_SOLVE_HIGH",
    "HUMAN_ROBOT_SOLVE_LOW",
    "HUMAN_ROBOT_TIMES",
    "NEAR_GOAL",
    "REACHABLE_DT",
    "REACHABLE_PATHS",
    "HumanRobotAgreement",
    "frt_disagreement_locations",
    "human_robot_grid_agreement",
    "human_robot_grid_record",
    "human_robot_random_cases",
    "human_robot_report",
    "sampled_reachable_points",
]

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
