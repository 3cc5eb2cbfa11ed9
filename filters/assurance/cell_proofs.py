"""What can be proved of one chunk of dyadic cells of (x, β): the prover's unit of work.

A cell is proved

* **outside** (:data:`~filters.model.proved_cells.OUTSIDE`) where a sound upper bound of V over
  the cell is below δ: no state of S = {V ≥ δ} lies in it;
* **into S** (:data:`~filters.model.proved_cells.INTO_S`) under a candidate u where no state of the
  cell collides, and, over the box of every explicit Euler successor of the cell (every state, every
  disturbance: :meth:`IntervalNetwork.successor_box`), no state collides, the box lies in the
  model's box (a successor beyond it leaves S, which is defined within it) and a sound lower bound
  of V is at least δ. Every state of S in such a cell then has a step that stays in S;
* **into S under any control** (:data:`~filters.model.proved_cells.ANY_CONTROL`): the same for
  the whole control set at once (tried first, where the cell's centre keeps every candidate's
  worst successor in S): the verified filter then lets any action through there unbounded;
* **safe** (:data:`~filters.model.proved_cells.SAFE`): into S, and V ≥ δ proved on the whole cell
  (only with ``ProofSettings.mark_safe``: it costs one more bound per cell and proves nothing more
  of the claim).

:func:`classify_cells` is a backend chunk function (``function(vf, settings, chunk)``). It holds
numpy's OpenBLAS at one thread while it runs: the bounds' matrix products are small, and a
multi-threaded BLAS on a busy machine runs them ~10× slower.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters.model.blas_threads import numpy_blas_limit
from filters.model.bounds import CANDIDATE_SIGNS, IntervalNetwork
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import ANY_CONTROL, INTO_S, OUTSIDE, SAFE, UNPROVED
from filters.model.value_function import ValueFunction

__all__ = ["CELL_SLACK", "ProofSettings", "cell_boxes", "classify_cells", "collision_free", "interval_network"]

#: the relative widening of every cell before it is bounded: covers the rounding of
#: box_low + index · s (a product and a sum) whatever the cell
CELL_SLACK = 8 * 2.0**-52


@dataclass(frozen=True)
class ProofSettings:
    """What a chunk of cells is proved against."""

    level: float
    dt: float
    tau: float
    box_low: tuple[float, ...]
    box_high: tuple[float, ...]
    method: str = "crown"
    collision_radius: float = 0.25
    mark_safe: bool = False


_NETWORKS: dict[int, IntervalNetwork] = {}


def interval_network(vf: ValueFunction, tau: float | None = None) -> IntervalNetwork:
    """The interval network of ``vf``'s float64 copy at τ (default: the horizon), cached per process."""
    key = id(vf.original.network)
    tau = vf.horizon if tau is None else float(tau)
    cached = _NETWORKS.get(key)
    if cached is None or cached.tau != tau:
        cached = IntervalNetwork(NumpyValueNetwork.from_network(vf.network, dtype=np.float64), tau)
        _NETWORKS[key] = cached
    return cached


def cell_boxes(box_low, box_high, depth: int | np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cells' boxes, widened outward by :data:`CELL_SLACK` of the box's magnitude."""
    low_box, high_box = np.asarray(box_low, dtype=np.float64), np.asarray(box_high, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64).reshape(-1, 1)
    step = (high_box - low_box) / np.exp2(depth)
    index = np.asarray(index, dtype=np.float64)
    slack = CELL_SLACK * np.maximum(np.abs(low_box), np.abs(high_box))
    return low_box + index * step - slack, low_box + (index + 1) * step + slack


def collision_free(radius: float, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Whether every state of each box keeps ‖(x1, x2)‖ > R (the env's collision test is ≤ R)."""
    near = [
        np.where((low[:, i] <= 0) & (high[:, i] >= 0), 0.0, np.minimum(low[:, i] ** 2, high[:, i] ** 2)) for i in (0, 1)
    ]
    # the two squares and the sum round down by at most 3 ulp of numbers below 2: 1e-15 covers it
    return (near[0] + near[1]) * (1 - 1e-15) > radius**2


def _centre_scores(network: IntervalNetwork, settings: ProofSettings, centre: np.ndarray) -> np.ndarray:
    """(candidates, N): each candidate's worst successor V of the cells' centres over three
    disturbances. An upper bound of what a cell's sound lower bound can reach: it orders the
    candidates and skips the hopeless ones (a heuristic: skipping never makes a proof unsound)."""
    system = network.system
    count = len(centre)
    d_bar = float(getattr(system, "pursuer_turn_rate", 0.0))
    scores = np.empty((len(CANDIDATE_SIGNS), count))
    for c, sign in enumerate(CANDIDATE_SIGNS):
        u_low, _ = network.candidate_controls(centre, centre, sign)
        worst = np.full(count, np.inf)
        for d in (-d_bar, 0.0, d_bar):
            following = system.euler_step(
                centre[:, :-1], u_low[:, None], np.full((count, 1), d), centre[:, -1:], settings.dt
            )
            worst = np.minimum(worst, network.network.value(following, settings.tau, centre[:, -1:]))
        scores[c] = worst
    return scores


def _controls(network: IntervalNetwork, low: np.ndarray, high: np.ndarray, sign: int | None):
    """The control interval of candidate ``sign`` over the cells, or (None) of the whole control
    set: [−ū, ū] with ū the high vertex's upper bound (which covers the env's float64 saturation
    of any action to ±(4 + β))."""
    if sign is not None:
        return network.candidate_controls(low, high, sign)
    _, top = network.candidate_controls(low, high, 1)
    return -top, top


def _successors_proved(
    network: IntervalNetwork, settings: ProofSettings, low: np.ndarray, high: np.ndarray, sign: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """(proved, leaves_box) per cell under candidate ``sign`` (None: every control): every
    successor is proved in S, or some successor may lie beyond the model's box (its bounded
    coordinates) or collide."""
    system = network.system
    s_low, s_high = network.successor_box(low, high, *_controls(network, low, high, sign), settings.dt)
    bounded = [i for i in range(system.state_dim) if i not in system.periodic_dims]
    inside = np.all(
        (s_low[:, bounded] >= system.state_low[bounded]) & (s_high[:, bounded] <= system.state_high[bounded]), axis=1
    )
    inside &= collision_free(settings.collision_radius, s_low, s_high)
    proved = np.zeros(len(low), dtype=bool)
    if inside.any():
        v_low, _ = network.value_bounds(s_low[inside], s_high[inside], settings.method)
        proved[inside] = v_low >= settings.level
    return proved, ~inside


def classify_cells(vf: ValueFunction, settings: ProofSettings, chunk: tuple[int, np.ndarray]) -> dict[str, np.ndarray]:
    """What can be proved of each cell of a chunk (depth, index (n, d)): ``status`` (OUTSIDE, SAFE,
    INTO_S, ANY_CONTROL or UNPROVED), ``control`` (a SAFE or INTO_S cell's candidate), ``leaves_box`` (an
    unproved cell whose hopeful candidates all have successors beyond the model's box or in
    collision), ``bounded`` (how many network bounds were computed)."""
    with numpy_blas_limit():
        return _classify(interval_network(vf, settings.tau), settings, *chunk)


def _classify(network: IntervalNetwork, settings: ProofSettings, depth: int, index: np.ndarray) -> dict:
    low, high = cell_boxes(settings.box_low, settings.box_high, depth, index)
    count = len(low)
    status = np.full(count, UNPROVED, dtype=np.uint8)
    control = np.zeros(count, dtype=np.int8)
    leaves_box = np.zeros(count, dtype=bool)
    bounded = 0
    level = settings.level
    centre = 0.5 * (low + high)
    scores = _centre_scores(network, settings, centre)
    order = np.argsort(-scores, axis=0)  # (candidates, count): the best candidate first
    free = collision_free(settings.collision_radius, low, high)
    signs = np.asarray(CANDIDATE_SIGNS)
    every = np.flatnonzero(free & (scores.min(axis=0) >= level))
    if len(every):
        proved, leaves = _successors_proved(network, settings, low[every], high[every], None)
        bounded += int(np.sum(~leaves))
        status[every[proved]] = ANY_CONTROL
    for rank in range(len(CANDIDATE_SIGNS)):
        rows = np.flatnonzero((status == UNPROVED) & free)
        chosen_candidate = order[rank, rows]
        hopeful = scores[chosen_candidate, rows] >= level
        rows, chosen_candidate = rows[hopeful], chosen_candidate[hopeful]
        for c, sign in enumerate(signs):
            chosen = rows[chosen_candidate == c]
            if not len(chosen):
                continue
            proved, leaves = _successors_proved(network, settings, low[chosen], high[chosen], int(sign))
            bounded += int(np.sum(~leaves))
            leaves_box[chosen] |= leaves
            status[chosen[proved]] = INTO_S
            control[chosen[proved]] = sign
    leaves_box[status != UNPROVED] = False
    centre_value = network.network.value(centre[:, :-1], settings.tau, centre[:, -1:])
    # SAFE needs V ≥ δ on the cell (only where the centre has it); OUTSIDE needs V < δ (likewise)
    safe_rows = np.flatnonzero((status == INTO_S) & (centre_value >= level)) if settings.mark_safe else np.zeros(0, int)
    below = np.flatnonzero((status == UNPROVED) & (centre_value < level))
    both = np.concatenate([safe_rows, below])
    if len(both):
        v_low, v_high = network.value_bounds(low[both], high[both], settings.method)
        bounded += len(both)
        status[safe_rows[v_low[: len(safe_rows)] >= level]] = SAFE
        status[below[v_high[len(safe_rows) :] < level]] = OUTSIDE
    return {"status": status, "control": control, "leaves_box": leaves_box, "bounded": np.int64(bounded)}
