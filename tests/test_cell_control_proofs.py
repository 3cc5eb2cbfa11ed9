"""The verified filter's proofs per (cell, control sub-interval), kept across steps
(:mod:`filters.assurance.cell_control_proofs`): the kept path decides as the per-state bounds do,
a proved pair holds its claim at sampled states, controls and disturbances, and the shortcut for
states far beyond the model's box changes no decision."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from filters.assurance.cell_control_proofs import CHILDREN, PROVED, CellControlProofs
from filters.assurance.verified_filter import VerifiedFilter
from filters.model.air3d_bounds import air3d_successors_beyond
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import INTO_S, SAFE, ProvedCells

SHIPPED = Path(__file__).resolve().parents[1] / "trained_models" / "air3d" / "proved_cells.npz"
DT = 0.0025


@pytest.fixture(scope="module")
def shipped_cells(vf):
    return ProvedCells.load(SHIPPED, tuple(vf.system.periodic_dims))


@pytest.fixture(scope="module", params=["default", "children", "raised"])
def kept(vf, shipped_cells, request):
    """A filter with kept pair proofs (the default ones; 8 sub-intervals bounded at their first
    meeting, children included; or those against a level 0.2 above the file's, where many policy
    actions and pairs are not proved) and one without, and what both decided on clustered states of
    candidate cells (several states and actions per cell, so that pairs recur)."""
    rng = np.random.default_rng(11)
    cells = shipped_cells
    rows = np.flatnonzero(np.isin(cells.kind, (INTO_S, SAFE)))
    low, high = cells.cell_bounds(cells.depth[rows], cells.index[rows])
    centre = 0.5 * (low + high)
    network = NumpyValueNetwork.from_network(vf.network, dtype=np.float64)
    near = rows[np.argsort(network.value(centre[:, :3], vf.horizon, centre[:, 3:]))[:200]]  # nearest S's boundary
    rows = np.concatenate([rng.choice(near, 20, replace=False), rng.choice(rows, 20, replace=False)])
    low, high = cells.cell_bounds(cells.depth[rows], cells.index[rows])
    points = np.concatenate([rng.uniform(low, high) for _ in range(6)])
    points = np.concatenate([points, rng.uniform(cells.box_low, cells.box_high, (40, 4))])  # anywhere, too
    actions = rng.uniform(-6.0, 6.0, (len(points), 1)).astype(np.float32)
    actions[::23] = np.nan
    actions[5::29] = rng.choice([-5.5, 5.5], len(actions[5::29]))[:, None]  # at or beyond saturation
    cached = VerifiedFilter(vf, cells=cells, dt=DT, bound_policy=True)
    if request.param != "default":
        cached.cell_controls = CellControlProofs(cells, cached.bounds, 8, bound_at=1, children=True)
    plain = VerifiedFilter(vf, cells=cells, dt=DT, bound_policy=True, control_splits=0)
    if request.param == "raised":  # both decide against δ + 0.2 (the cells' candidates stay as filed)
        cached.level = plain.level = cells.level + 0.2
    decisions = []
    for _ in range(2):  # the second pass meets every pair again
        for point, action in zip(points, actions, strict=True):
            decisions.append(
                (cached.decide_one(point[:3], point[3:], action), plain.decide_one(point[:3], point[3:], action))
            )
    return cached, decisions


def test_the_kept_pair_proofs_decide_as_the_state_bounds_do(kept):
    """Same action and details as bounding every state (successor_lower is NaN where a pair proved
    the policy: bounded over the whole cell, not at the state, whose own bound then proves it too)."""
    cached, decisions = kept
    by_pair = 0
    for (applied, details), (plain_applied, plain) in decisions:
        assert np.array_equal(applied, plain_applied, equal_nan=True)
        assert set(details) == set(plain)
        for name, value in details.items():
            if name != "successor_lower":
                assert value == plain[name], name
        lower, plain_lower = details["successor_lower"], plain["successor_lower"]
        if math.isnan(lower) and not math.isnan(plain_lower):  # a pair proved the policy
            by_pair += 1
            assert details["source"] == "policy" and details["in_proved_cell"] and plain_lower >= cached.level
        else:
            assert lower == plain_lower or (math.isnan(lower) and math.isnan(plain_lower))
    unproved = sum(not plain["policy_proved"] and plain["in_proved_cell"] for _, (_, plain) in decisions)
    assert unproved > len(decisions) // (5 if cached.level > cached.cells.level else 30)  # unproved ones met too
    kept_proofs = cached.cell_controls
    assert by_pair > len(decisions) // 8  # the pairs proved many policy actions of the candidate cells
    assert bool(kept_proofs.children) == kept_proofs.use_children  # with children, some proved on them only
    assert kept_proofs.memory_bytes == len(cached.cells.depth) * kept_proofs.splits


def proved_boxes(proofs) -> list[tuple[list[float], list[float], int]]:
    """(box low, box high, sub-interval) of every proved pair and proved child."""
    boxes = []
    verdicts = np.frombuffer(bytes(proofs._verdicts), dtype=np.uint8)
    for slot in np.flatnonzero((verdicts == PROVED) | (verdicts == CHILDREN)).tolist():
        row, k = divmod(slot, proofs.splits)
        depth, index = int(proofs.cells.depth[row]), proofs.cells.index[row].tolist()
        if verdicts[slot] == PROVED:
            boxes.append((*proofs.box(depth, index), k))
            continue
        for child, half in enumerate(proofs._offsets):
            if (proofs.children[slot] >> child) & 1:
                boxes.append((*proofs.box(depth + 1, [2 * i + h for i, h in zip(index, half, strict=True)]), k))
    return boxes


def test_a_proved_pair_holds_what_it_proves(vf, kept):
    """Every sampled state of a proved box (the corners among them), under sampled controls of its
    sub-interval (its ends among them) and disturbances of [−d̄, d̄], steps to V ≥ δ in the box."""
    cached, _ = kept
    proofs = cached.cell_controls
    system = vf.system
    network = NumpyValueNetwork.from_network(vf.network, dtype=np.float64)
    rng = np.random.default_rng(12)
    boxes = proved_boxes(proofs)
    assert len(boxes) > 30
    d_bar = float(system.pursuer_turn_rate)
    for low, high, k in boxes:
        points = rng.uniform(low, high, (64, 4))
        points[:2] = low, high
        controls = rng.uniform(proofs.edges[k], proofs.edges[k + 1], (64, 1))
        controls[:2, 0] = proofs.edges[k], proofs.edges[k + 1]
        for d in (-d_bar, rng.uniform(-d_bar, d_bar), d_bar):
            following = system.euler_step(points[:, :3], controls, np.full((64, 1), d), points[:, 3:], DT)
            assert np.all(np.abs(following[:, :2]) <= 1.0)
            assert np.all(network.value(following, vf.horizon, points[:, 3:]) >= cached.level)


def test_a_control_finds_the_sub_interval_that_holds_it(vf, shipped_cells):
    proofs = VerifiedFilter(vf, cells=shipped_cells, dt=DT, bound_policy=True).cell_controls
    edges = proofs.edges
    assert len(edges) == proofs.splits + 1 and edges[0] == -edges[-1] and edges[-1] >= 4.0 + system_beta_top(vf)
    rng = np.random.default_rng(13)
    controls = np.concatenate([rng.uniform(edges[0], edges[-1], 2000), edges, np.nextafter(edges, 0)])
    for control in controls.tolist():
        k = proofs.part(control)
        assert 0 <= k < proofs.splits and edges[k] <= control <= edges[k + 1]
    assert proofs.part(np.nextafter(edges[-1], np.inf)) == -1 and proofs.part(math.nan) == -1


def system_beta_top(vf) -> float:
    return float(np.max(vf.system.beta_high))


def test_a_pair_is_bounded_at_its_third_meeting_and_forgotten_with_another_level(vf, shipped_cells):
    """The verdicts belong to one δ (and τ, dt, method): another δ counts the meetings afresh."""
    chooser = VerifiedFilter(vf, cells=shipped_cells, dt=DT, bound_policy=True)
    row = int(np.flatnonzero(shipped_cells.kind == INTO_S)[0])
    low, high = shipped_cells.cell_bounds(shipped_cells.depth[row : row + 1], shipped_cells.index[row : row + 1])
    point = (0.5 * (low + high))[0]
    counts = []
    for meeting in range(7):
        if meeting == 4:
            chooser.level = chooser.level + 1e-3
        chooser.decide_one(point[:3], point[3:], np.array([0.1], np.float32))
        counts.append(chooser.cell_controls.bounded)
    assert counts == [0, 0, 1, 1, 1, 1, 2]


def test_far_beyond_the_box_no_successor_box_is_inside(vf):
    """Where the shortcut says every successor box lies beyond the box, the boxes do."""
    chooser = VerifiedFilter(vf, cells=None, level=vf.certified_level, dt=DT, bound_policy=True)
    system = vf.system
    rng = np.random.default_rng(14)
    points = rng.uniform([-1.2, -1.2, -4.0, -1.5], [1.2, 1.2, 4.0, 1.5], (4000, 4))
    points[:1000, :2] = np.clip(points[:1000, :2], -1.0, 1.0) + rng.choice([-1, 1], (1000, 2)) * rng.uniform(
        0, 0.05, (1000, 2)
    )
    controls = rng.uniform(-5.5, 5.5, 4000)
    said = 0
    for point, control in zip(points, controls, strict=True):
        reach = abs(control)
        if air3d_successors_beyond(system, point.tolist(), reach, DT):
            said += 1
            low, high = chooser.bounds.successor_box(point[None], point[None], [-reach], [reach], DT)
            assert not chooser._inside_box(low, high)[0]
    assert 500 < said < 3900  # both answers met


@pytest.mark.parametrize("gap", [0.0, 1e-3, 0.02, 0.1])
def test_the_one_state_decision_is_the_batched_decision_beyond_the_box(vf, shipped_cells, gap):
    """Just beyond the box's faces (where the shortcut may or may not apply) decide_one decides as
    decide does."""
    chooser = VerifiedFilter(vf, cells=shipped_cells, dt=DT, bound_policy=True)
    rng = np.random.default_rng(15)
    points = rng.uniform(shipped_cells.box_low, shipped_cells.box_high, (40, 4))
    side = rng.integers(0, 2, 40)
    points[np.arange(40), side] = rng.choice([-1, 1], 40) * (1.0 + gap + rng.uniform(0, 1e-3, 40))
    actions = rng.uniform(-6.0, 6.0, (40, 1)).astype(np.float32)
    for point, action in zip(points, actions, strict=True):
        applied, details = chooser.decide(point[None, :3], point[None, 3:], action[None])
        one_applied, one = chooser.decide_one(point[:3], point[3:], action)
        assert np.array_equal(one_applied, applied[0])
        for name, value in details.items():
            expected = value[0].item()
            assert one[name] == expected or (math.isnan(one[name]) and math.isnan(expected)), name


def test_a_policy_that_fails_at_a_sampled_successor_is_never_proved(vf, shipped_cells):
    """Outside the proved cells the policy's bound is skipped where a sampled successor has V < δ:
    the bound itself is then below δ too (the shortcut changes no verdict)."""
    chooser = VerifiedFilter(vf, cells=shipped_cells, dt=DT, bound_policy=True)
    rng = np.random.default_rng(16)
    points = rng.uniform(shipped_cells.box_low, shipped_cells.box_high, (3000, 4))
    kind, _, _ = shipped_cells.lookup(points)
    points = points[~np.isin(kind, (INTO_S, SAFE, 4))][:300]
    controls = np.clip(rng.uniform(-6.0, 6.0, len(points)), -(4.0 + points[:, 3]), 4.0 + points[:, 3])
    skipped = 0
    for point, control in zip(points, controls, strict=True):
        if chooser._policy_fails_at_samples(point[None], float(control)):
            skipped += 1
            assert chooser._policy_lower(point[None], np.array([control]))[0] < chooser.level
    assert 30 < skipped < len(points)
