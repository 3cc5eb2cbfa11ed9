"""The verified filter's one-state path against its batched path: the proved cells' look-up on
Python floats (:meth:`ProvedCells.lookup_one`, its dense, dict and sorted tables) against
:meth:`ProvedCells.lookup`, :meth:`VerifiedFilter.decide_one` against :meth:`VerifiedFilter.decide`,
and the policy's IBP-first bound against the CROWN bound it stands in for."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from filters.assurance.verified_filter import VerifiedFilter
from filters.model import proved_cells as proved_cells_module
from filters.model.proved_cells import ProvedCells

SHIPPED = Path(__file__).resolve().parents[1] / "trained_models" / "air3d" / "proved_cells.npz"
LOW = np.array([-1.0, -1.0, -math.pi, -1.5])
HIGH = -LOW


def refined_cells(rng: np.random.Generator) -> ProvedCells:
    """Disjoint dyadic cells of depths 1 to 3 (each depth-1 cell kept, split once or twice, or
    dropped as unproved), of random kinds and candidates, periodic in x3."""
    depth, index = [], []
    for cell in np.ndindex(2, 2, 2, 2):
        choice = rng.integers(4)
        if choice == 1:
            depth.append(1), index.append(cell)
        elif choice >= 2:
            for child in np.ndindex(2, 2, 2, 2):
                inner = 2 * np.array(cell) + child
                if choice == 2 or rng.random() < 0.5:
                    depth.append(2), index.append(inner)
                else:
                    for grandchild in np.ndindex(2, 2, 2, 2):
                        if rng.random() < 0.8:
                            depth.append(3), index.append(2 * inner + grandchild)
    kind = rng.choice([1, 2, 3, 4], len(depth))
    control = np.where(np.isin(kind, (2, 3)), rng.choice([-1, 0, 1], len(depth)), 0)
    return ProvedCells(LOW, HIGH, np.array(depth), np.array(index), kind, control, 0.1, (2,))


def probe_points(rng: np.random.Generator, low: np.ndarray, high: np.ndarray, count: int) -> np.ndarray:
    """Uniform points of a box widened by a tenth, x3 also several periods away, and points on
    the faces and corners of the depth-3 grid (where two cells hold a point)."""
    span = high - low
    points = rng.uniform(low - 0.1 * span, high + 0.1 * span, (count, len(low)))
    points[: count // 4, 2] += 2 * math.pi * rng.integers(-3, 4, count // 4)
    grid = low + span * rng.integers(0, 9, (count // 4, len(low))) / 8
    return np.concatenate([points, grid, [np.full(len(low), np.nan)], [np.r_[0.0, 0.0, np.inf, 0.0]]])


@pytest.mark.parametrize("dense, as_dict", [(1 << 22, 1 << 18), (1 << 8, 1 << 18), (1 << 8, 0)])
def test_the_one_point_look_up_agrees_with_the_batched_one(monkeypatch, dense, as_dict):
    """Every table kind (dense, dict, sorted keys, chosen by the limits) finds the batched
    look-up's kind, candidate and row for every point, faces and points beyond the box included."""
    monkeypatch.setattr(proved_cells_module, "DENSE_CELLS", dense)
    monkeypatch.setattr(proved_cells_module, "DICT_CELLS", as_dict)
    rng = np.random.default_rng(0)
    cells = refined_cells(rng)
    assert set(np.unique(cells.depth)) == {1, 2, 3}
    points = probe_points(rng, LOW, HIGH, 4000)
    with np.errstate(invalid="ignore"):  # the NaN and infinite probes
        kind, control, row = cells.lookup(points)
    one = np.array([cells.lookup_one(point) for point in points])
    assert np.array_equal(one[:, 0], kind) and np.array_equal(one[:, 1], control) and np.array_equal(one[:, 2], row)
    assert (row >= 0).sum() > 1000 and (row < 0).sum() > 100  # both found and missed points were probed
    kinds = {type(table).__name__ for _, table in cells._one_point_tables()}
    assert kinds == {"ndarray"} if dense > 1 << 12 else kinds == {"ndarray", "dict" if as_dict else "tuple"}


@pytest.fixture(scope="module")
def shipped_cells(vf):
    return ProvedCells.load(SHIPPED, tuple(vf.system.periodic_dims))


def test_the_one_point_look_up_agrees_on_the_shipped_proof(shipped_cells):
    rng = np.random.default_rng(1)
    points = probe_points(rng, shipped_cells.box_low, shipped_cells.box_high, 20000)
    with np.errstate(invalid="ignore"):
        kind, control, row = shipped_cells.lookup(points)
    one = np.array([shipped_cells.lookup_one(point) for point in points])
    assert np.array_equal(one[:, 0], kind) and np.array_equal(one[:, 1], control) and np.array_equal(one[:, 2], row)
    assert len(np.unique(kind)) == 4  # unproved, outside S, into S, any control: every kind was met


@pytest.mark.parametrize("bound_policy", [False, True])
def test_the_one_state_decision_is_the_batched_decision(vf, shipped_cells, bound_policy):
    """decide_one gives decide's action and details for one state, wherever the state lies (in
    each kind of cell, outside the cells, beyond the box) and whatever the action (NaN included)."""
    # without the kept (cell, sub-interval) proofs: decide bounds every state (test_cell_control_proofs)
    chooser = VerifiedFilter(vf, cells=shipped_cells, dt=0.0025, bound_policy=bound_policy, control_splits=0)
    rng = np.random.default_rng(2)
    points = probe_points(rng, shipped_cells.box_low, shipped_cells.box_high, 160)[:-2]
    policy = rng.uniform(-6.0, 6.0, (len(points), 1)).astype(np.float32)
    policy[::17] = np.nan
    sources = set()
    for point, action in zip(points, policy, strict=True):
        applied, details = chooser.decide(point[None, :3], point[None, 3:], action[None])
        one_applied, one = chooser.decide_one(point[:3], point[3:], action)
        assert one_applied.shape == (1,) and one_applied.dtype == np.float32
        assert np.array_equal(one_applied, applied[0])
        assert set(one) == set(details)
        for name, value in details.items():
            expected = value[0].item()
            assert type(one[name]) is type(expected), name
            both_nan = name == "successor_lower" and math.isnan(expected) and math.isnan(one[name])
            assert one[name] == expected or both_nan, name
        sources.add(one["source"])
    assert {"policy", "cell", "none"} <= sources


def test_the_ibp_first_policy_bound_proves_what_crown_proves(vf, shipped_cells):
    """Where IBP settles the proof its bound stands (never above CROWN ∩ IBP's); where it leaves it
    open, the number is CROWN ∩ IBP's: the verdict against δ is the same on every box."""
    chooser = VerifiedFilter(vf, cells=shipped_cells, dt=0.0025, bound_policy=True)
    rng = np.random.default_rng(3)
    rows = np.flatnonzero(shipped_cells.kind == 3)[rng.choice(np.sum(shipped_cells.kind == 3), 300, replace=False)]
    low, high = shipped_cells.cell_bounds(shipped_cells.depth[rows], shipped_cells.index[rows])
    points = rng.uniform(low, high)
    controls = rng.uniform(-5.5, 5.5, len(points))
    fast = chooser._policy_lower(points, controls)
    full = chooser.successor_lower_bound(points[:, :3], points[:, 3:], controls[:, None])
    assert np.array_equal(fast >= chooser.level, full >= chooser.level)
    assert np.all(fast <= full)
    assert 0 < np.sum(fast >= chooser.level) < len(points)  # proved and unproved boxes both met
