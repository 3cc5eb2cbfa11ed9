"""The comparisons of a learned value function with a grid solution: set agreement (IoU,
false-safe and false-unsafe shares, MSE), the grid's gradient and the agreement of the optimal
controls near the boundary, and the tables they print. The scenario-specific checks build on them
(:mod:`filters.assurance.air3d_agreement`, :mod:`filters.assurance.human_robot_agreement`);
:mod:`filters.assurance.grid_agreement` is their command."""

from __future__ import annotations

import numpy as np

from filters.assurance.grid_solver import GridSolution
from filters.model.value_function import ValueFunction

__all__ = [
    "compare_sets",
    "compare_with_grid",
    "control_agreement",
    "crop_mask",
    "format_table",
    "grid_gradient",
    "values_on_grid",
]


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
    params = np.broadcast_to(np.asarray(solution.params, dtype=np.float64), (len(states), system.beta_dim))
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


def format_table(rows: list[dict[str, float]], columns: list[str]) -> str:
    """A fixed-width text table."""
    header = " | ".join(f"{c:>12}" for c in columns)
    lines = [header, "-" * len(header)]
    for row in rows:
        lines.append(" | ".join(f"{row[c]:>12.4g}" for c in columns))
    return "\n".join(lines)
