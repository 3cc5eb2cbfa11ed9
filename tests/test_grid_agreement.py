"""The shipped Air3D model against the hj_reachability grid solver (coarse grid, fast)."""

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.grid_agreement import AIR3D_BETAS, air3d_grid_agreement
from safe_envs import get_system

hj = pytest.importorskip("hj_reachability", reason="needs the 'verify' extra")
torch.set_num_threads(1)

COARSE_GRID = (41, 41, 24)  # agrees with the 121×121×64 benchmark within 0.01 IoU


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
        # the fine-grid figures are in the model's JSON; β = −1.5 (the largest tube) is the hard case
        hard = row["beta"] < -1.0
        assert row["iou"] >= (0.88 if hard else 0.94), row
        assert row["false_safe"] <= (0.02 if hard else 0.01), row
        assert row["mse"] <= (1.5e-3 if hard else 5e-4), row


def test_shipped_model_tube_grows_monotonically_as_beta_falls():
    vf = load_value_function("air3d")
    rng = np.random.default_rng(0)
    states = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (100_000, 3))
    volumes = [np.mean(vf.value(states, [beta]) < 0) for beta in np.linspace(1.5, -1.5, 13)]
    assert np.all(np.diff(volumes) > 0), volumes


def test_adapter_reproduces_hj_reachabilitys_own_air3d():
    """The description-driven dynamics give the grid solver what its hand-written Air3d gives it."""
    import jax.numpy as jnp

    from filters.assurance.grid_solver import solve_brt_on_grid

    beta, shape = 0.5, (31, 31, 16)
    low, high = np.array([-1.5, -1.5, -np.pi]), np.array([1.5, 1.5, np.pi])
    ours = solve_brt_on_grid(get_system("air3d"), [beta], shape, low, high, times=np.array([0.0, 0.5]))
    reference_dynamics = hj.systems.Air3d(0.75, 0.75, 4 + beta, 3.0)
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.array(low), jnp.array(high)), shape, periodic_dims=2
    )
    initial = jnp.linalg.norm(grid.states[..., :2], axis=-1) - 0.25
    settings = hj.SolverSettings.with_accuracy("high", hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
    reference = hj.solve(settings, reference_dynamics, grid, jnp.array([0.0, -0.5]), initial, progress_bar=False)
    np.testing.assert_allclose(ours.values[-1], np.asarray(reference[-1]), atol=1e-5)


def test_control_agreement_is_measured_near_the_boundary(coarse_rows):
    """The metric itself: a grid built from the model's own V agrees with the model everywhere,
    and the shipped model agrees with the coarse grid in most boundary states (the fine-grid
    figures per β are in the README)."""
    from filters.assurance.grid_agreement import control_agreement
    from filters.assurance.grid_solver import GridSolution

    rows, solutions = coarse_rows
    for row in rows:
        assert row["boundary_points"] > 100 and 0.7 <= row["control_agreement"] <= 1.0, row
    vf = load_value_function("air3d")
    axes = [np.linspace(-1, 1, 81), np.linspace(-1, 1, 81), np.linspace(-np.pi, np.pi, 48, endpoint=False)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    own = vf.value(mesh.reshape(-1, 3), [0.0]).reshape(mesh.shape[:-1])
    itself = GridSolution(axes, np.array([0.0, 1.0]), np.stack([own, own]), np.array([0.0]))
    same = control_agreement(vf, itself)
    assert same["control_agreement"] >= 0.97  # central differences vs autograd
    assert same["weighted_control_agreement"] >= 0.99  # the few sign flips sit where Gᵀ∇V ≈ 0
    flipped = control_agreement(vf, GridSolution(axes, np.array([0.0, 1.0]), np.stack([-own, -own]), np.array([0.0])))
    assert flipped["control_agreement"] <= 0.1  # the opposite gradient: opposite controls
    assert flipped["weighted_control_agreement"] <= 0.05  # ... which attain the worst control effect
