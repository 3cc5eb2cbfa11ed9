"""Ground truth from a grid solver (hj_reachability, JAX on the CPU), for systems of up to ~4D.

The grid solver is driven by the same system description as the network: a thin adapter turns
a :class:`~safe_envs.systems.ControlAffineSystem` at fixed β into an ``hj_reachability``
dynamics object. Needs the optional ``verify`` extra (``pip install -e .[verify]``).

:func:`solve_brt_cases` solves one grid per parameter case on a backend
(:mod:`filters.assurance.backend`): in this process, or one Ray task per case. The solve is
deterministic on the CPU (the same bits with one XLA thread or many), so both give the same
arrays; the cache files are read and written by the driver only.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from filters.assurance.backend import Backend, using_backend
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
    params = np.asarray(params, dtype=np.float64).reshape(system.beta_dim)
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


def _cache_path(
    system: ControlAffineSystem,
    params: np.ndarray,
    grid_shape: tuple[int, ...],
    domain_low: np.ndarray,
    domain_high: np.ndarray,
    cache_dir: str | Path,
    accuracy: str,
) -> Path:
    """The ``.npz`` file of a solve at τ = horizon, keyed by its arguments."""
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
    return Path(cache_dir) / f"{system.name}_{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"


def _read_cached(path: Path, dimensions: int) -> GridSolution:
    with np.load(path) as data:
        coordinates = [data[f"coordinate_{i}"] for i in range(dimensions)]
        return GridSolution(coordinates, data["times"], data["values"], data["params"])


def _write_cached(path: Path, solution: GridSolution) -> None:
    """Write the file whole or not at all (a partial file, renamed when complete)."""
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
    path = _cache_path(system, params, grid_shape, domain_low, domain_high, cache_dir, accuracy)
    if path.exists():
        return _read_cached(path, len(grid_shape))
    solution = solve_brt_on_grid(
        system, params, grid_shape, domain_low, domain_high, accuracy=accuracy, progress_bar=progress_bar
    )
    _write_cached(path, solution)
    return solution


@dataclass(frozen=True)
class GridProblem:
    """What every case of :func:`solve_brt_cases` shares: the system, the grid and the times."""

    system: ControlAffineSystem
    grid_shape: tuple[int, ...]
    domain_low: np.ndarray | None
    domain_high: np.ndarray | None
    times: np.ndarray | None
    accuracy: str


def _solve_case(vf: None, problem: GridProblem, params: np.ndarray) -> GridSolution:
    """One case of :func:`solve_brt_cases` (a backend's chunk function; no model: ``vf`` is None)."""
    return solve_brt_on_grid(
        problem.system,
        params,
        problem.grid_shape,
        problem.domain_low,
        problem.domain_high,
        times=problem.times,
        accuracy=problem.accuracy,
    )


def solve_brt_cases(
    system: ControlAffineSystem,
    cases: Sequence[Any],
    grid_shape: tuple[int, ...],
    domain_low: np.ndarray | None = None,
    domain_high: np.ndarray | None = None,
    times: np.ndarray | None = None,
    accuracy: str = "high",
    cache_dir: str | Path | None = None,
    backend: str | Backend | None = None,
    address: str | None = None,
    desc: str | None = None,
) -> list[GridSolution]:
    """:func:`solve_brt_on_grid` for each parameter case (β), in case order, one task per case.

    ``backend``: ``"serial"`` (default), ``"ray"`` (with ``address``, see
    :mod:`filters.assurance.backend`) or a backend object; each case is one chunk, and a Ray worker
    solves it with jax on one CPU thread. ``cache_dir`` (only with the default ``times``, 0 and the
    horizon): the cases already solved there are read, the others solved and written, by this
    process only. ``desc``: a progress bar of that title, advancing as cases finish.
    """
    if cache_dir is not None and times is not None:
        raise ValueError("cache_dir keeps solves at the default times (0 and the horizon): pass times=None")
    cases = [np.asarray(case, dtype=np.float64).reshape(system.beta_dim) for case in cases]
    problem = GridProblem(
        system,
        tuple(int(points) for points in grid_shape),
        None if domain_low is None else np.asarray(domain_low, dtype=np.float64),
        None if domain_high is None else np.asarray(domain_high, dtype=np.float64),
        None if times is None else np.asarray(times, dtype=np.float64),
        accuracy,
    )
    solutions: list[GridSolution | None] = [None] * len(cases)
    paths: list[Path | None] = [None] * len(cases)
    if cache_dir is not None:
        low = system.state_low if domain_low is None else problem.domain_low
        high = system.state_high if domain_high is None else problem.domain_high
        for index, case in enumerate(cases):
            paths[index] = _cache_path(system, case, problem.grid_shape, low, high, cache_dir, accuracy)
            if paths[index].exists():
                solutions[index] = _read_cached(paths[index], len(problem.grid_shape))
    missing = [index for index, solution in enumerate(solutions) if solution is None]
    if missing:
        with using_backend(backend, address) as runner:
            solved = runner.map(_solve_case, None, problem, [cases[i] for i in missing], desc=desc, unit="case")
        for index, solution in zip(missing, solved, strict=True):
            solutions[index] = solution
            if paths[index] is not None:
                _write_cached(paths[index], solution)
    return solutions
