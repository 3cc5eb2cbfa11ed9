"""Checks around the proof: the proved share of S, counterexamples to the claim, a depth estimate.

* :func:`proved_share`: the share of S's volume in proved cells, from uniform samples of the box;
* :func:`find_counterexamples`: states of S at which none of the controls tried (the filter's
  three candidates among them) keeps the worst-case successor in S; each one refutes the
  invariance claim for the candidates there, whatever bounds one uses;
* :func:`depth_estimate`: what the branch and bound would prove and cost at each depth, from the
  cells of sampled states.
"""

from __future__ import annotations

import importlib
import inspect
import math
import time
from typing import NamedTuple

import numpy as np

from filters.assurance.cell_proofs import ProofSettings, classify_cells, interval_network
from filters.model.bounds import evaluation_error
from filters.model.proved_cells import PROVED_KINDS, UNPROVED, ProvedCells
from filters.model.value_function import ValueFunction
from safe_envs.scenarios import get_scenario

__all__ = [
    "Counterexamples",
    "default_dt",
    "default_level",
    "depth_estimate",
    "find_counterexamples",
    "proof_settings",
    "proved_share",
]


def default_level(vf: ValueFunction) -> float:
    """δ by default: the model's certified level."""
    level = vf.certified_level
    if level is None:
        raise ValueError("the model has no certified level: pass level=δ (--level)")
    return level


def default_dt(scenario: str) -> float:
    """The env's own step: its constructor's default ``dt``."""
    entry = get_scenario(scenario).entry_point
    if isinstance(entry, str):
        module, name = entry.split(":")
        entry = getattr(importlib.import_module(module), name)
    return float(inspect.signature(entry).parameters["dt"].default)


def proof_settings(
    vf: ValueFunction,
    *,
    level: float | None = None,
    dt: float | None = None,
    method: str = "crown",
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> ProofSettings:
    """The settings of a proof of ``vf`` (defaults: the certified level, the env's step, the
    model's box of (x, β), V at the horizon)."""
    system = vf.system
    if box is None:
        box = (
            np.concatenate([system.state_low, system.beta_low]),
            np.concatenate([system.state_high, system.beta_high]),
        )
    low_box, high_box = (np.asarray(b, dtype=np.float64).reshape(-1) for b in box)
    return ProofSettings(
        default_level(vf) if level is None else float(level),
        default_dt(system.name) if dt is None else float(dt),
        float(vf.horizon),
        tuple(low_box.tolist()),
        tuple(high_box.tolist()),
        method,
        float(getattr(system, "collision_radius", 0.0)),
    )


def proved_share(
    vf: ValueFunction,
    cells: ProvedCells,
    tau: float,
    samples: int = 100_000,
    seed: int = 0,
    unexamined: ProvedCells | None = None,
) -> tuple[float, float, float, float]:
    """(share of S's volume in proved cells, its standard error, S's share of the box, and the
    proved share of the part of S outside ``unexamined``), from uniform samples of the box and V
    (float64 copy) at each. ``unexamined``: the cells a stopped search has not examined (BUDGET).
    Stopped in its first stage, whose uniform random order makes the last figure an estimate of
    what that stage proves once finished; stopped later, it only says how much of S outside the
    cells still to be split is proved. Without ``unexamined`` the last figure is the first."""
    rng = np.random.default_rng(seed + 1)
    points = rng.uniform(cells.box_low, cells.box_high, (samples, len(cells.box_low)))
    network = interval_network(vf, tau).network
    n = vf.system.state_dim
    values = network.value(points[:, :n], tau, points[:, n:])
    in_s = values >= cells.level
    if not in_s.any():
        return float("nan"), float("nan"), 0.0, float("nan")
    kind, _, _ = cells.lookup(points[in_s])
    proved = np.isin(kind, PROVED_KINDS)
    share = float(np.mean(proved))
    error = math.sqrt(max(share * (1 - share), 1e-12) / int(in_s.sum()))
    examined = np.ones(len(proved), dtype=bool)
    if unexamined is not None and len(unexamined.depth):
        examined = unexamined.lookup(points[in_s])[2] < 0
    within = float(np.mean(proved[examined])) if examined.any() else float("nan")
    return share, error, float(in_s.mean()), within


# ----- counterexamples ----------------------------------------------------------------------------
def find_counterexamples(
    vf: ValueFunction,
    level: float,
    dt: float,
    samples: int = 100_000,
    seed: int = 0,
    controls: int = 21,
    disturbances: int = 13,
    inward: float = 1e-6,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> Counterexamples:
    """States (k, n + p) of S from which none of ``controls`` controls (the filter's three
    candidates among them) keeps every successor in S: a refutation of claim (1), which speaks of
    the candidates, at each, whatever bounds one uses (with each one's shortfall, and how many
    boundary states were examined).

    Pairs of random nearby states on either side of {V = δ} are bisected onto it, moved inward by
    ``inward`` in V (along ∇ₓV, β fixed), and kept where V ≥ δ + 10 η while, for each of
    ``controls`` controls spread over the whole control set (the filter's three candidates among
    them), some of ``disturbances`` disturbances gives a successor (the env's Euler step) inside
    the model's box with V < δ − 10 η (a successor beyond the box is not counted against a
    control). η bounds the float64 evaluation's error (:func:`filters.model.bounds.evaluation_error`,
    ~10⁻¹¹), so each kept state is a counterexample of the exact function, not of rounding.
    ``box``: search this part of the model's box only.
    """
    system = vf.system
    network = interval_network(vf).network
    tau = float(vf.horizon)
    n = system.state_dim
    eta = 10 * evaluation_error(network, tau)
    low = np.concatenate([system.state_low, system.beta_low])
    high = np.concatenate([system.state_high, system.beta_high])
    if box is not None:  # search within a part of the model's box
        low, high = (np.asarray(b, dtype=np.float64).reshape(-1) for b in box)
    rng = np.random.default_rng(seed + 2)

    def value(points: np.ndarray) -> np.ndarray:
        return network.value(points[:, :n], tau, points[:, n:])

    a = rng.uniform(low, high, (samples, len(low)))
    b = np.clip(a + rng.normal(0.0, 0.05, a.shape) * (high - low) / 2, low, high)
    va, vb = value(a), value(b)
    keep = (va >= level) != (vb >= level)
    inside, outside = np.where((va >= level)[:, None], a, b)[keep], np.where((va >= level)[:, None], b, a)[keep]
    for _ in range(48):
        middle = 0.5 * (inside + outside)
        above = value(middle) >= level
        inside[above], outside[~above] = middle[above], middle[~above]
    _, gradient = network.value_and_gradient(inside[:, :n], tau, inside[:, n:])
    norm = np.maximum(np.sum(gradient**2, axis=1), 1e-12)
    states = inside.copy()
    states[:, :n] += (inward + eta) * gradient / norm[:, None]
    states = states[(value(states) >= level + eta) & np.all((states >= low) & (states <= high), axis=1)]
    examined = len(states)
    if not len(states):
        return Counterexamples(np.zeros((0, len(low))), np.zeros(0), 0)
    x, beta = states[:, :n], states[:, n:]
    bound = np.asarray(system.control_set.high(x, beta), dtype=np.float64)[:, 0]
    d_low = np.asarray(system.disturbance_set.low(x, beta), dtype=np.float64)[:, 0]
    d_high = np.asarray(system.disturbance_set.high(x, beta), dtype=np.float64)[:, 0]
    best = np.full(len(states), -np.inf)
    bounded = [i for i in range(n) if i not in system.periodic_dims]
    for fraction in np.linspace(-1.0, 1.0, controls):
        worst = np.full(len(states), np.inf)
        for share in np.linspace(0.0, 1.0, disturbances):
            d = d_low + share * (d_high - d_low)
            following = system.euler_step(x, (fraction * bound)[:, None], d[:, None], beta, dt)
            in_box = np.all(
                (following[:, bounded] >= system.state_low[bounded])
                & (following[:, bounded] <= system.state_high[bounded]),
                axis=1,
            )
            successor = np.where(in_box, network.value(following, tau, beta), np.inf)
            worst = np.minimum(worst, successor)
        best = np.maximum(best, worst)
    refuted = best < level - eta
    return Counterexamples(states[refuted], level - best[refuted], examined)


class Counterexamples(NamedTuple):
    """What :func:`find_counterexamples` found."""

    #: the states (k, n + p): in S, yet every control tested has a successor in the box below δ
    states: np.ndarray
    #: δ minus the best control's worst successor V, per state (> 0)
    shortfall: np.ndarray
    #: how many states on (just inside) S's boundary were examined
    boundary_states: int


# ----- an extrapolation from sampled cells -----------------------------------------------------
def depth_estimate(
    vf: ValueFunction,
    *,
    level: float | None = None,
    dt: float | None = None,
    depths: tuple[int, ...] = (5, 6, 7, 8, 9),
    points: int = 200,
    method: str = "crown",
    seed: int = 0,
) -> list[dict[str, float]]:
    """What the branch and bound would prove and cost at each depth, from sampled points.

    For ``points`` uniform states of S and as many of the box, the cell holding each at every depth
    of ``depths`` is classified (:func:`classify_cells`). A state of S counts as proved at depth k
    if one of its cells at depths ≤ k is proved (SAFE or INTO_S); a box state is decided at k if one of its cells at
    depths ≤ k is SAFE or OUTSIDE. The branch and bound examines at depth k the children of the
    cells undecided at k − 1: about 16^k · (undecided share at k − 1) cells, each at the measured
    seconds per cell of that depth. Returns one row per depth."""
    system = vf.system
    settings = proof_settings(vf, level=level, dt=dt, method=method)
    low_box, high_box = np.asarray(settings.box_low), np.asarray(settings.box_high)
    network = interval_network(vf, settings.tau).network
    n = system.state_dim
    rng = np.random.default_rng(seed + 3)
    candidates = rng.uniform(low_box, high_box, (40 * points, len(low_box)))
    in_s = network.value(candidates[:, :n], settings.tau, candidates[:, n:]) >= level
    safe_points = candidates[in_s][:points]
    box_points = rng.uniform(low_box, high_box, (points, len(low_box)))
    every = np.concatenate([safe_points, box_points])
    proved = np.zeros(len(every), dtype=bool)  # proved at some depth so far
    decided = np.zeros(len(every), dtype=bool)
    rows = []
    previous_undecided = 1.0
    for depth in depths:
        unit = (every - low_box) / (high_box - low_box)
        index = np.clip(np.floor(unit * 2**depth), 0, 2**depth - 1).astype(np.int64)
        todo = np.flatnonzero(~decided)
        started = time.process_time()
        result = classify_cells(vf, settings, (depth, index[todo])) if len(todo) else None
        seconds = time.process_time() - started
        if result is not None:
            status = result["status"]
            proved[todo[np.isin(status, PROVED_KINDS)]] = True
            decided[todo[status != UNPROVED]] = True
        in_box = slice(len(safe_points), None)
        undecided = float(np.mean(~decided[in_box]))
        per_cell = seconds / max(len(todo), 1)
        cells = 16.0**depth * previous_undecided
        rows.append(
            {
                "depth": depth,
                "cell_width_x1": float((high_box[0] - low_box[0]) / 2**depth),
                "proved_share_of_S": float(np.mean(proved[: len(safe_points)])),
                "undecided_share_of_box": undecided,
                "cells_examined": cells,
                "seconds_per_cell": per_cell,
                "cpu_seconds": cells * per_cell,
            }
        )
        previous_undecided = undecided
    return rows
