"""The shipped Air3D model against the hj_reachability grid solver (coarse grid, fast)."""

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.validation import AIR3D_BETAS, air3d_grid_agreement
from safe_envs.systems import get_system

hj = pytest.importorskip("hj_reachability", reason="needs the 'verify' extra")
torch.set_num_threads(1)

COARSE_GRID = (61, 61, 32)


@pytest.fixture(scope="module")
def coarse_rows():
    vf = load_value_function("air3d")
    rows, solutions = air3d_grid_agreement(vf, COARSE_GRID)
    return rows, solutions


def test_grid_solver_starts_from_the_target_and_the_tube_grows_as_authority_falls(coarse_rows):
    _, solutions = coarse_rows
    system = get_system("air3d")
    volumes = []
    for beta in AIR3D_BETAS:
        solution = solutions[beta]
        states = solution.states()
        np.testing.assert_allclose(solution.values[0], system.target(states, np.array([beta])), atol=1e-5)
        assert np.all(solution.values[-1] <= solution.values[0] + 1e-6), "a BRT value can only fall below l"
        volumes.append(np.mean(solution.values[-1] < 0))
    assert np.all(np.diff(volumes) < 0), f"grid tube must shrink as beta grows: {volumes}"


def test_shipped_model_agrees_with_the_grid_solver(coarse_rows):
    rows, _ = coarse_rows
    for row in rows:
        # thresholds hold against this coarse grid; the fine-grid figures are in the model's JSON
        assert row["iou"] >= 0.90, row
        assert row["false_safe"] <= 0.03, row
        assert row["mse"] <= 1e-3, row


def test_shipped_model_tube_grows_monotonically_as_beta_falls():
    vf = load_value_function("air3d")
    rng = np.random.default_rng(0)
    states = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (100_000, 3))
    volumes = [np.mean(vf.value(states, [beta]) < 0) for beta in np.linspace(1.5, -1.5, 13)]
    assert np.all(np.diff(volumes) > 0), volumes
