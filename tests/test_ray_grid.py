"""The grid-truth solves on Ray give the serial arrays and tables bit for bit, in case order, with
jax on one CPU thread in the workers and the cache written by the driver only
(filters.assurance.grid_solver.solve_brt_cases)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.backend import WORKER_XLA_FLAGS
from filters.assurance.grid_agreement import air3d_grid_agreement
from filters.assurance.grid_solver import solve_brt_cases
from safe_envs import get_system

ray = pytest.importorskip("ray")
pytest.importorskip("hj_reachability", reason="needs the 'verify' extra")

torch.set_num_threads(1)

AIR3D_GRID = (31, 31, 16)  # coarse: the property is the equality, not the figures
AIR3D_BETAS = (-1.5, 0.75)
HUMAN_CASES = ((-1.0, 0.0, 1.0), (1.2, 1.0, 0.2))
HUMAN_BOX = ((-2.5, -2.5), (2.5, 2.5))


def _assert_same_solutions(on_ray, serial) -> None:
    assert len(on_ray) == len(serial)
    for mine, theirs in zip(on_ray, serial, strict=True):
        for name in ("times", "values", "params"):
            a, b = getattr(mine, name), getattr(theirs, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert all(np.array_equal(a, b) for a, b in zip(mine.coordinates, theirs.coordinates, strict=True))


class _NoSolves:
    """A backend that refuses to run anything: a cached case must not reach a backend."""

    name = "none"

    def map(self, *args, **kwargs):
        raise AssertionError("a cached case was solved again")


def test_the_air3d_grid_agreement_on_ray_equals_the_serial_run_and_the_driver_caches_it(cluster, tmp_path):
    vf = load_value_function("air3d")
    serial_rows, serial_solutions = air3d_grid_agreement(vf, AIR3D_GRID, betas=AIR3D_BETAS)
    ray_rows, ray_solutions = air3d_grid_agreement(
        vf, AIR3D_GRID, betas=AIR3D_BETAS, backend=cluster, cache_dir=str(tmp_path)
    )
    assert list(ray_solutions) == list(AIR3D_BETAS)
    _assert_same_solutions(list(ray_solutions.values()), list(serial_solutions.values()))
    assert ray_rows == serial_rows  # every IoU, rate and MSE, exactly
    assert [row["beta"] for row in ray_rows] == list(AIR3D_BETAS)
    assert all(np.isfinite(value) for row in serial_rows for value in row.values())
    # the cases differ (so case order is tested): the tube at β = −1.5 is the larger one
    assert serial_rows[0]["grid_volume_fraction"] > serial_rows[1]["grid_volume_fraction"]
    # the driver wrote one file per β, and a second run reads them without solving
    assert len(list(tmp_path.glob("*.npz"))) == len(AIR3D_BETAS)
    cached_rows, cached = air3d_grid_agreement(
        vf, AIR3D_GRID, betas=AIR3D_BETAS, backend=_NoSolves(), cache_dir=str(tmp_path)
    )
    _assert_same_solutions(list(cached.values()), list(serial_solutions.values()))
    assert cached_rows == serial_rows


def test_the_human_robot_solves_on_ray_come_back_in_case_order_with_the_serial_arrays(cluster):
    system = get_system("human_robot")
    times = np.array([0.0, 1.0, 1.5])
    serial = solve_brt_cases(system, HUMAN_CASES, (41, 41), *HUMAN_BOX, times)
    on_ray = solve_brt_cases(system, HUMAN_CASES, (41, 41), *HUMAN_BOX, times, backend=cluster)
    _assert_same_solutions(on_ray, serial)
    assert [tuple(solution.params) for solution in on_ray] == list(HUMAN_CASES)
    assert not np.array_equal(serial[0].values, serial[1].values), "the cases must give different tubes"


def _worker_jax(vf, shared, chunk):
    """What jax runs on in the process that runs this chunk."""
    import jax

    return vf, os.environ.get("XLA_FLAGS", ""), os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE"), jax.default_backend()


def test_a_worker_runs_jax_on_one_cpu_thread_without_claiming_memory_up_front(cluster):
    for model, flags, preallocate, platform in cluster.map(_worker_jax, None, None, [0, 1]):
        assert model is None  # no model was sent
        assert all(flag in flags.split() for flag in WORKER_XLA_FLAGS), flags
        assert preallocate == "false" and platform == "cpu"
