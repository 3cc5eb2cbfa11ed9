"""Agreement between a learned value function and a grid solver's ground truth.

The grid solves run on a backend (:func:`filters.assurance.grid_solver.solve_brt_cases`); the
comparisons with the model run in the driver.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from filters.assurance.backend import Backend
from filters.assurance.grid_solver import GridSolution, solve_brt_cases
from filters.model.value_function import ValueFunction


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
