"""The deterministic proof's pieces: sound network bounds (filters.model.bounds), the proved cells'
file (filters.model.proved_cells), the prover (filters.assurance.prove) and the verified filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from filters.assurance.prove import ProofSettings, classify_cells, find_counterexamples, main, prove
from filters.assurance.verified_filter import VerifiedFilter, VerifiedFilterWrapper
from filters.model.bounds import (
    CANDIDATE_SIGNS,
    IntervalNetwork,
    evaluation_error,
    interval_cos,
    interval_sin,
    sin_relaxation,
)
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import ANY_CONTROL, INTO_S, OUTSIDE, PROVED_KINDS, SAFE, UNPROVED, ProvedCells

LOW = np.array([-1.0, -1.0, -math.pi, -1.5])
HIGH = -LOW
DT = 0.0025


@pytest.fixture(scope="module")
def network(vf):
    return NumpyValueNetwork.from_network(vf.network, dtype=np.float64)


@pytest.fixture(scope="module")
def bounds(network):
    return IntervalNetwork(network, 1.0)


@pytest.fixture(scope="module")
def level(vf):
    return vf.certified_level


def random_boxes(rng, count, depths):
    """Boxes of random position with widths (HIGH − LOW) / 2^depth, depth drawn from ``depths``."""
    width = (HIGH - LOW) / np.exp2(rng.choice(depths, count))[:, None]
    low = rng.uniform(LOW, HIGH - width)
    return low, low + width


def inside(rng, low, high, per_box):
    """(boxes, per_box, 4) uniform points of each box, the corners among them."""
    points = low[:, None] + rng.uniform(0, 1, (len(low), per_box, low.shape[1])) * (high - low)[:, None]
    points[:, 0], points[:, 1] = low, high
    return points


def values(network, points):
    flat = points.reshape(-1, 4)
    return network.value(flat[:, :3], 1.0, flat[:, 3:]).reshape(points.shape[:-1])


def test_the_trigonometric_enclosures_hold_every_sampled_value():
    rng = np.random.default_rng(0)
    centre = rng.uniform(-60, 60, 400)
    width = np.concatenate([rng.uniform(0, 0.2, 200), rng.uniform(0, 8, 200)])
    low, high = centre - width / 2, centre + width / 2
    z = low[:, None] + rng.uniform(0, 1, (400, 500)) * (high - low)[:, None]
    z[:, 0], z[:, 1] = low, high
    for enclosure, function in ((interval_sin, np.sin), (interval_cos, np.cos)):
        lower, upper = enclosure(low, high)
        assert np.all(function(z) >= lower[:, None]) and np.all(function(z) <= upper[:, None])
    slope, b_low, b_high = sin_relaxation(low, high)
    gap = np.sin(z) - slope[:, None] * z
    assert np.all(gap >= b_low[:, None]) and np.all(gap <= b_high[:, None])
    # tight where it can be: a small interval's relaxation gap is second order in its width
    small = width[:200] < 0.05
    assert np.all((b_high - b_low)[:200][small] <= width[:200][small] ** 2 / 4 + 1e-12)


@pytest.mark.parametrize("method", ["ibp", "mean_value", "crown"])
def test_the_bounds_of_v_hold_at_every_sampled_point(network, bounds, method):
    rng = np.random.default_rng(1)
    low, high = random_boxes(rng, 24, [3, 5, 6, 8, 10, 12])
    v_low, v_high = bounds.value_bounds(low, high, method)
    sampled = values(network, inside(rng, low, high, 2000))
    slack = evaluation_error(network, 1.0)  # the float64 evaluation's own rounding
    assert np.all(sampled >= v_low[:, None] - slack) and np.all(sampled <= v_high[:, None] + slack)
    if method == "crown":  # and they mean something: within a small factor of the sampled range
        small = (high - low)[:, 0] <= 2 / 2**8
        assert np.all((v_high - v_low)[small] < 3 * (sampled.max(1) - sampled.min(1))[small] + 1e-6)


def test_a_degenerate_box_bounds_v_to_rounding(network, bounds):
    rng = np.random.default_rng(2)
    points = rng.uniform(LOW, HIGH, (16, 4))
    v_low, v_high = bounds.value_bounds(points, points)
    value = network.value(points[:, :3], 1.0, points[:, 3:])
    assert np.all(v_low <= value) and np.all(value <= v_high) and np.all(v_high - v_low < 1e-9)


def test_the_successor_bounds_hold_every_sampled_successor(vf, network, bounds):
    system = vf.system
    rng = np.random.default_rng(3)
    low, high = random_boxes(rng, 12, [6, 8, 10])
    for sign in CANDIDATE_SIGNS:
        v_low, v_high, s_low, s_high = bounds.successor_bounds(low, high, sign, DT)
        points = inside(rng, low, high, 300).reshape(-1, 4)
        x, beta = points[:, :3], points[:, 3:]
        # the candidate as the env applies it: a float32 action, saturated to ±(4 + β)
        action = (sign * (4.0 + beta)).astype(np.float32).astype(np.float64)
        control = system.control_set.project(action, x, beta)
        d = rng.uniform(-3.0, 3.0, (len(points), 1))
        d[:8] = np.array([[-3.0], [3.0]] * 4)
        following = system.euler_step(x, control, d, beta, DT).reshape(len(low), -1, 3)
        later = network.value(following.reshape(-1, 3), 1.0, beta).reshape(len(low), -1)
        slack = evaluation_error(network, 1.0)
        assert np.all(later >= v_low[:, None] - slack) and np.all(later <= v_high[:, None] + slack)
        # the box holds the successors (x3 up to the env's wrap)
        for i in (0, 1):
            assert np.all((following[..., i] >= s_low[:, None, i]) & (following[..., i] <= s_high[:, None, i]))
        turns = np.round((following[..., 2] - s_low[:, None, 2]) / (2 * math.pi) - 0.5)
        unwrapped = following[..., 2] - 2 * math.pi * turns
        assert np.all((unwrapped >= s_low[:, None, 2] - 1e-12) & (unwrapped <= s_high[:, None, 2] + 1e-12))


def test_the_evaluation_error_bound_covers_the_float32_copy(vf, network):
    rng = np.random.default_rng(4)
    points = rng.uniform(LOW, HIGH, (4000, 4))
    exact = network.value(points[:, :3], 1.0, points[:, 3:])
    single = vf.numpy_network.value(points[:, :3], 1.0, points[:, 3:])
    assert np.max(np.abs(single - exact)) <= evaluation_error(network, 1.0, np.float32)
    assert evaluation_error(network, 1.0) < 1e-9


def small_proof(vf, tmp_path):
    """A proof of a small part of the box around states of S and outside it (a few seconds)."""
    box = (np.array([0.25, -0.5, 0.0, 1.125]), np.array([0.375, -0.375, math.pi / 8, 1.3125]))
    return prove(vf, box=box, min_depth=0, max_depth=2, share_samples=4000, counterexample_samples=0)


@pytest.fixture(scope="module")
def proof(vf, tmp_path_factory):
    return small_proof(vf, tmp_path_factory.mktemp("proof"))


def test_the_proof_file_round_trips_in_small_integer_types(proof, tmp_path):
    path = proof.save(tmp_path / "proved_cells.npz")
    assert not list(tmp_path.glob("*.tmp.npz"))  # written through a temporary file, then replaced
    cells = ProvedCells.load(path)
    for name in ("box_low", "box_high", "depth", "index", "kind", "control"):
        assert np.array_equal(getattr(cells, name), getattr(proof.cells, name)), name
    assert cells.level == proof.cells.level
    with np.load(path) as data:
        assert data["depth"].dtype == np.uint8 and data["index"].dtype == np.uint8
        assert data["kind"].dtype == np.uint8 and data["control"].dtype == np.int8
        assert data["box_low"].shape == (4,) and data["index"].shape == (len(cells.depth), 4)
        assert float(data["level"]) == proof.settings.level and bool(data["complete"]) == proof.complete
        assert len(data["unproved_depth"]) == len(proof.unproved_depth)
    # every cell's centre looks up its own row; the volumes of all cells fill the box
    low, high = cells.cell_bounds(cells.depth, cells.index)
    kind, control, row = cells.lookup((low + high) / 2)
    assert np.array_equal(row, np.arange(len(cells.depth)))
    assert np.array_equal(kind, cells.kind) and np.array_equal(control, cells.control)
    unproved = np.sum(np.exp2(-4.0 * proof.unproved_depth))
    assert math.isclose(cells.volume_fraction() + unproved, 1.0, abs_tol=1e-12)
    assert lookups_outside_the_box_are_unproved(cells)


def lookups_outside_the_box_are_unproved(cells):
    kind, _, row = cells.lookup(cells.box_high[None] + 1.0)
    return kind[0] == UNPROVED and row[0] == -1


def test_a_proved_cell_holds_what_it_proves(vf, network, proof, level):
    system = vf.system
    cells = proof.cells
    assert np.isin(cells.kind, [SAFE, INTO_S, ANY_CONTROL, OUTSIDE]).all()
    assert np.sum(cells.kind == INTO_S) > 0 and np.sum(cells.kind == ANY_CONTROL) > 0
    low, high = cells.cell_bounds(cells.depth, cells.index)
    rng = np.random.default_rng(5)
    points = inside(rng, low, high, 400)
    sampled = values(network, points)
    safe, outside = cells.kind == SAFE, cells.kind == OUTSIDE
    assert np.all(sampled[safe] >= level) and np.all(sampled[outside] < level)
    for row in np.flatnonzero(np.isin(cells.kind, PROVED_KINDS)):
        x, beta = points[row, :, :3], points[row, :, 3:]
        # the cell's candidate; in an ANY_CONTROL cell, random controls of the whole set
        fraction = rng.uniform(-1.0, 1.0, (len(x), 1)) if cells.kind[row] == ANY_CONTROL else cells.control[row]
        control = system.control_set.project(fraction * (4.0 + beta), x, beta)
        for d in np.linspace(-3.0, 3.0, 7):
            following = system.euler_step(x, control, np.full((len(x), 1), d), beta, DT)
            assert np.all(np.abs(following[:, :2]) <= 1.0)
            assert np.all(network.value(following, 1.0, beta) >= level)
        assert np.all(np.hypot(x[:, 0], x[:, 1]) > system.collision_radius)


def test_the_classification_of_cells_that_straddle_or_leave_is_unproved(vf, level):
    settings = ProofSettings(level, DT, 1.0, tuple(LOW), tuple(HIGH))
    # the whole box (depth 0): straddles {V = δ}; a corner cell at x1 = 1: its successors leave the box
    result = classify_cells(vf, settings, (0, np.zeros((1, 4), dtype=np.int64)))
    assert result["status"][0] == UNPROVED
    result = classify_cells(vf, settings, (7, np.array([[127, 64, 64, 100]])))
    assert result["status"][0] == UNPROVED and result["leaves_box"][0]


@pytest.fixture(scope="module")
def counterexamples(vf, level):
    return find_counterexamples(vf, level, DT, samples=6_000, seed=0)


def test_counterexamples_refute_the_invariance_claim(vf, network, level, counterexamples):
    """States of S at which no candidate keeps every successor in S: checked here afresh, with
    other disturbances than the search's."""
    system = vf.system
    found = counterexamples
    states = found.states
    assert len(states) > 0 and found.boundary_states > len(states) and np.all(found.shortfall > 0)
    x, beta = states[:, :3], states[:, 3:]
    assert np.all(network.value(x, 1.0, beta) > level)
    for sign in CANDIDATE_SIGNS:
        control = system.control_set.project(sign * (4.0 + beta), x, beta)
        worst = np.full(len(x), np.inf)
        for d in np.linspace(-3.0, 3.0, 61):
            following = system.euler_step(x, control, np.full((len(x), 1), d), beta, DT)
            worst = np.minimum(worst, network.value(following, 1.0, beta))
        assert np.all(worst < level)


def test_the_verified_filter_passes_proved_actions_and_applies_proved_candidates(vf, proof, counterexamples):
    system = vf.system
    chooser = VerifiedFilter(vf, cells=proof.cells, dt=DT, bound_policy=True)
    rng = np.random.default_rng(6)
    # deep in S (far from the pursuer, β nominal): every action is proved safe and passes
    deep = np.array([[0.9, 0.0, 0.0]]).repeat(4, 0)
    beta = np.ones((4, 1))
    policy = rng.uniform(-5.0, 5.0, (4, 1)).astype(np.float32)
    applied, details = chooser.decide(deep + [[-0.1, 0, 0]], beta, policy)
    assert details["policy_proved"].all() and np.array_equal(applied, policy)
    # in a proved cell, an action that cannot be proved (NaN) is replaced by the cell's candidate
    low, high = proof.cells.cell_bounds(proof.cells.depth, proof.cells.index)
    row = int(np.flatnonzero(np.isin(proof.cells.kind, PROVED_KINDS))[0])
    centre = ((low + high) / 2)[row]
    applied, details = chooser.decide(centre[None, :3], centre[None, 3:], np.array([[np.nan]], np.float32))
    expected = proof.cells.control[row] * system.control_set.high(centre[None, :3], centre[None, 3:])
    assert details["source"][0] == "cell" and details["proved"][0] and details["in_proved_cell"][0]
    assert np.allclose(applied, expected)
    # at a counterexample nothing can be proved: the best candidate is applied and the step flagged
    state = counterexamples.states[:1]
    applied, details = chooser.decide(state[:, :3], state[:, 3:], np.zeros((1, 1), np.float32))
    assert not details["proved"][0] and details["source"][0] == "none" and details["outside_proved_cells"][0]


def test_the_verified_wrapper_steps_an_env(vf, proof):
    import gymnasium as gym

    import safe_envs  # noqa: F401  (registers the envs)

    assert not VerifiedFilterWrapper(gym.make("ParamAir3D-v0"), vf, cells=proof.cells).verified_filter.bound_policy
    # with the per-state bounds: far from the pursuer every step of the policy is proved
    make = gym.make("ParamAir3D-v0", beta_schedule="constant")
    env = VerifiedFilterWrapper(make, vf, cells=proof.cells, bound_policy=True)
    env.reset(seed=0, options={"relative": (0.8, 0.0, 0.0)})
    for _ in range(3):
        _, _, terminated, _, info = env.step(np.array([5.0], np.float32))
        assert info["verified_proved"] and not terminated
    with pytest.raises(ValueError, match="other weights|dt"):
        VerifiedFilter(vf, cells=proof.cells, dt=0.01)


def test_the_command_writes_the_file(tmp_path, capsys):
    out = tmp_path / "cells.npz"
    main(
        ["air3d", "--min-depth", "0", "--max-depth", "0", "--share-samples", "2000", "--counterexamples", "0"]
        + ["--out", str(out)]
    )
    printed = capsys.readouterr().out
    assert "proved share of S's volume: 0.0000%" in printed and out.is_file()
    cells = ProvedCells.load(out)
    assert len(cells.depth) == 0 and not bool(cells.extra["complete"])


def test_a_stopped_search_resumes_to_the_same_cells(vf, proof, tmp_path):
    """A search cut off after its first round (its checkpoint written after each) goes on with
    ``resume=True`` to the cells an uninterrupted search proves."""
    from filters.assurance.backend import SerialBackend
    from filters.assurance.proof_checks import proof_settings
    from filters.assurance.proof_search import SearchState, search
    from filters.assurance.prove import _fingerprint

    box = (np.array([0.25, -0.5, 0.0, 1.125]), np.array([0.375, -0.375, math.pi / 8, 1.3125]))
    settings = proof_settings(vf, box=box)
    fingerprint = _fingerprint(vf, settings, 0, 2, 0)
    path = tmp_path / "search.checkpoint.npz"

    class Interrupted(SerialBackend):
        calls = 0

        def map(self, *args, **kwargs):
            Interrupted.calls += 1
            if Interrupted.calls > 1:
                raise KeyboardInterrupt
            return super().map(*args, **kwargs)

    state = SearchState.start(0, 4, 0)
    with pytest.raises(KeyboardInterrupt):
        search(
            vf, settings, state, Interrupted(), max_depth=2, seed=0, chunk_cells=128,
            checkpoint=lambda s: s.save(path, fingerprint), checkpoint_s=0.0,
        )  # fmt: skip
    stopped = SearchState.load(path, fingerprint)
    assert not stopped.done and stopped.examined > 0
    with pytest.raises(ValueError, match="another depths"):
        prove(vf, box=box, min_depth=0, max_depth=3, share_samples=0, checkpoint=path, resume=True)
    resumed = prove(vf, box=box, min_depth=0, max_depth=2, share_samples=0, checkpoint=path, resume=True)
    for name in ("depth", "index", "kind", "control"):
        assert np.array_equal(getattr(resumed.cells, name), getattr(proof.cells, name)), name
    assert np.array_equal(resumed.unproved_index, proof.unproved_index)
    assert resumed.cells_examined == proof.cells_examined


def test_the_cheap_verified_mode_decides_inside_proved_cells_without_a_bound(vf, proof):
    """bound_policy=False: any action passes in an ANY_CONTROL cell, another proved cell applies
    its candidate at once, and neither computes a bound."""
    cells = proof.cells
    chooser = VerifiedFilter(vf, cells=cells, dt=DT, bound_policy=False)
    low, high = cells.cell_bounds(cells.depth, cells.index)
    centre = (low + high) / 2
    policy = np.full((len(centre), 1), 5.0, np.float32)
    applied, details = chooser.decide(centre[:, :3], centre[:, 3:], policy)
    every, candidate = cells.kind == ANY_CONTROL, cells.kind == INTO_S
    assert details["policy_proved"][every].all() and np.array_equal(applied[every], policy[every])
    assert np.all(details["source"][candidate] == "cell") and details["proved"][every | candidate].all()
    assert np.isnan(details["successor_lower"][every | candidate]).all()  # nothing bounded
    # outside the proved cells: a candidate by sampled successors, flagged unproved
    applied, details = chooser.decide(np.array([[0.8, 0.0, 0.0]]), np.ones((1, 1)), np.array([[5.0]], np.float32))
    assert details["outside_proved_cells"][0] and not details["proved"][0] and details["source"][0] == "none"
    assert abs(abs(float(applied[0, 0])) - 5.0) < 1e-6 or applied[0, 0] == 0.0
