"""Ground truth from a grid solver (hj_reachability, JAX on the CPU), for systems of up to ~4D.

The grid solver is driven by the same system description as the network: a thin adapter turns
a :class:`~safe_envs.systems.ControlAffineSystem` at fixed β into an ``hj_reachability``
dynamics object. Needs the optional ``verify`` extra (``pip install -e .[verify]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safe_envs.systems import ControlAffineSystem


def _import_hj():
    try:
        import hj_reachability as hj
        import jax.numpy as jnp
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("the grid solver needs the optional 'verify' extra: pip install -e '.[verify]'") from error
    return hj, jnp


@dataclass
class GridSolution:
    """Values of a BRT on a grid: ``values[k]`` at time-to-go ``times[k]``."""

    coordinates: list[np.ndarray]
    times: np.ndarray
    values: np.ndarray
    params: np.ndarray

    def states(self) -> np.ndarray:
        """All grid points, shape (*grid_shape, n)."""
        return np.stack(np.meshgrid(*self.coordinates, indexing="ij"), axis=-1)


def _make_dynamics(system: ControlAffineSystem, params: np.ndarray):
    hj, jnp = _import_hj()
    beta = jnp.asarray(params, dtype=jnp.float32)
    avoid = system.problem == "avoid"

    class DescribedDynamics(hj.Dynamics):
        """hj_reachability view of a system description at fixed β."""

        def __init__(self):
            # The sets are not used by hj itself here: optimal inputs come from the description.
            super().__init__(
                control_mode="max" if avoid else "min",
                disturbance_mode="min" if avoid else "max",
                control_space=None,
                disturbance_space=None,
            )

        def __call__(self, state, control, disturbance, time):
            return system.dynamics(state, control, disturbance, beta)

        def optimal_control_and_disturbance(self, state, time, grad_value):
            control = system.optimal_control(state, grad_value, beta)
            disturbance = system.optimal_disturbance(state, grad_value, beta) if system.has_disturbance else None
            return control, disturbance

        def partial_max_magnitudes(self, state, time, value, grad_value_box):
            return system.max_rate_magnitudes(state, beta)

    return DescribedDynamics()


def solve_brt_on_grid(
    system: ControlAffineSystem,
    params: np.ndarray,
    grid_shape: tuple[int, ...],
    domain_low: np.ndarray | None = None,
    domain_high: np.ndarray | None = None,
    times: np.ndarray | None = None,
    accuracy: str = "high",
    progress_bar: bool = False,
) -> GridSolution:
    """Solve the HJI variational inequality of ``system`` at fixed β on a grid.

    ``times`` are times-to-go in [0, horizon] (default: 0 and the horizon). Solve on a box
    larger than the region you compare on: the tube reaches in from outside it.
    """
    if system.has_constraint:
        raise NotImplementedError(
            f"{system.name} is a reach-avoid problem; the grid bridge solves avoid and reach only"
        )
    hj, jnp = _import_hj()
    params = np.asarray(params, dtype=np.float64).reshape(system.param_dim)
    low = system.state_low if domain_low is None else np.asarray(domain_low, dtype=np.float64)
    high = system.state_high if domain_high is None else np.asarray(domain_high, dtype=np.float64)
    if len(grid_shape) != system.state_dim:
        raise ValueError(f"grid_shape has {len(grid_shape)} entries, {system.name} has {system.state_dim} states")
    times = np.array([0.0, system.horizon]) if times is None else np.asarray(times, dtype=np.float64)
    if times[0] != 0.0 or np.any(np.diff(times) <= 0):
        raise ValueError("times must start at 0 and increase")

    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.asarray(low), jnp.asarray(high)),
        tuple(grid_shape),
        periodic_dims=tuple(system.periodic_dims) if system.periodic_dims else None,
    )
    beta = jnp.asarray(params, dtype=jnp.float32)
    initial = system.target(grid.states, jnp.broadcast_to(beta, grid.states.shape[:-1] + beta.shape))
    settings = hj.SolverSettings.with_accuracy(accuracy, hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
    # hj_reachability integrates backwards in time: t = −τ.
    values = hj.solve(settings, _make_dynamics(system, params), grid, -jnp.asarray(times), initial, progress_bar)
    return GridSolution(
        coordinates=[np.asarray(c, dtype=np.float64) for c in grid.coordinate_vectors],
        times=times,
        values=np.asarray(values, dtype=np.float64),
        params=params,
    )


def interpolate_grid(solution: GridSolution, states: np.ndarray, time_index: int = -1) -> np.ndarray:
    """Multilinear interpolation of a grid solution at states (N, n), periodic dims wrapped."""
    from scipy.interpolate import RegularGridInterpolator

    values = solution.values[time_index]
    coordinates = list(solution.coordinates)
    states = np.array(states, dtype=np.float64)
    for dim, axis in enumerate(coordinates):
        spacing = axis[1] - axis[0]
        if np.isclose(axis[-1] + spacing - axis[0], 2 * np.pi):  # periodic: append the wrapped slice
            coordinates[dim] = np.append(axis, axis[-1] + spacing)
            values = np.concatenate([values, np.take(values, [0], axis=dim)], axis=dim)
            states[:, dim] = (states[:, dim] - axis[0]) % (2 * np.pi) + axis[0]
    interpolator = RegularGridInterpolator(coordinates, values, bounds_error=False, fill_value=None)
    return interpolator(states)


def solve_brt_on_grid_cached(
    system: ControlAffineSystem,
    params: np.ndarray,
    grid_shape: tuple[int, ...],
    domain_low: np.ndarray,
    domain_high: np.ndarray,
    cache_dir: str,
    accuracy: str = "high",
    progress_bar: bool = False,
) -> GridSolution:
    """:func:`solve_brt_on_grid` at τ = horizon, cached as an ``.npz`` file keyed by its arguments."""
    import hashlib
    import json
    from pathlib import Path

    key = json.dumps(
        [
            system.name,
            system.describe(),
            np.asarray(params, float).tolist(),
            list(grid_shape),
            np.asarray(domain_low, float).tolist(),
            np.asarray(domain_high, float).tolist(),
            accuracy,
        ],
        sort_keys=True,
    )
    path = Path(cache_dir) / f"{system.name}_{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    if path.exists():
        with np.load(path) as data:
            coordinates = [data[f"coordinate_{i}"] for i in range(len(grid_shape))]
            return GridSolution(coordinates, data["times"], data["values"], data["params"])
    solution = solve_brt_on_grid(
        system, params, grid_shape, domain_low, domain_high, accuracy=accuracy, progress_bar=progress_bar
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".tmp.npz")
    np.savez_compressed(
        partial,
        times=solution.times,
        values=solution.values,
        params=solution.params,
        **{f"coordinate_{i}": c for i, c in enumerate(solution.coordinates)},
    )
    partial.replace(path)
    return solution
