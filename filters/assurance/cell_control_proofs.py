"""Proofs per (proved cell, control sub-interval), made where a pair recurs and kept across steps.

Why: with ``bound_policy=True`` the verified filter (:mod:`filters.assurance.verified_filter`)
proves the policy's own action at each step where the state's cell does not prove every control:
one interval bound per step, most of the mode's cost. A state's cell and the sub-interval holding
its action recur from step to step, so one bound over the whole pair serves every later step that
meets it: a look-up. A pair is bounded at its third meeting (``bound_at``), not its first: the
bound over a whole cell needs CROWN about as often as not (some ten interval passes), and a pair
met once or twice would not repay it.

The claim of a proved pair (cell c, sub-interval k): every explicit Euler successor of every
(x, β) of c's box, under every control u ∈ [e_k, e_{k+1}] and every disturbance, lies in the
model's box and has V ≥ δ by a sound lower bound (the filter's: IBP, CROWN where IBP leaves the
verdict open). c's box is the proof file's cell widened outward by
:data:`~filters.assurance.cell_proofs.CELL_SLACK` of the box's magnitude, as the prover widens it,
and computed here in Python floats. With ``children``, where the whole cell is not proved, its 2^d
children (the cells of the next depth inside it, widened alike) are bounded in one call, and the
proved ones kept as bits. A policy action is proved where its control u (as the env saturates it) lies in
[e_k, e_{k+1}] and the state's (x, β) in a proved box (the cell's or a proved child's): both are
checked by exact float comparisons against the very numbers the bound was computed over. The
successor box holds every real number of those intervals, so the rounding of the edges and boxes
themselves does not matter.

The edges: e_0 = −U < e_1 < … < e_K = U, K equal parts of [−U, U], U the upper end of the high
candidate's interval at the system's largest β (every saturated control lies in it). A control
beyond it, or a state outside its cell's box (a periodic coordinate a period away, say), is not
proved here: the filter bounds it as before.

Exactness: the verdicts are keyed by the cell's row in one :class:`ProvedCells` (its depth and
index) and the sub-interval k, and belong to one context (δ, τ, dt, the bound's method); a change
of context empties them. A negative verdict is kept too (the filter then bounds the state itself).
Memory: one byte per (cell, sub-interval) for its verdict or its meetings so far, cells × K bytes
allocated on first use (3.3 MB for the shipped proof's 826,369 cells at K = 4); with ``children``,
also one dict entry (an int of 2^d bits) per pair whose whole cell failed but some child was
proved: at most cells × K entries, in practice the few thousand pairs a run meets.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from filters.assurance.cell_proofs import CELL_SLACK
from filters.model.bounds import IntervalNetwork
from filters.model.proved_cells import ProvedCells

__all__ = ["NOT_PROVED", "PROVED", "UNKNOWN", "CellControlProofs"]

#: a pair's verdict: not yet bounded, proved over the whole cell, bounded and not proved (nor any
#: child of the cell), proved on some of the cell's children (their bits in ``children``)
UNKNOWN, PROVED, NOT_PROVED, CHILDREN = 0, 1, 2, 3
#: a pair not yet bounded that was met j + 1 times holds MET + j (below ``bound_at`` meetings)
MET = 4

#: ``bound(box_low (N, d), box_high (N, d), u_low, u_high) → V's lower bounds (N,) over the successors``
SuccessorBound = Callable[[np.ndarray, np.ndarray, float, float], np.ndarray]


class CellControlProofs:
    """The verdicts of (cell, control sub-interval) pairs, bounded when met (see the module
    docstring). ``splits``: K, the number of equal sub-intervals of the control range.
    ``bound_at``: a pair is bounded at its ``bound_at``-th meeting (before it, the filter bounds the
    state: a pair met once or twice would not repay its bound over the whole cell, which needs
    CROWN about as often as not). ``children``: where the whole cell is not proved, bound its 2^d
    children too (more pairs proved, at 2^d more boxes each: on the benchmark's random policy it
    cost more than it saved)."""

    def __init__(
        self, cells: ProvedCells, bounds: IntervalNetwork, splits: int = 4, bound_at: int = 3, children: bool = False
    ):
        if int(splits) < 1 or not 1 <= int(bound_at) <= 200:
            raise ValueError(f"splits must be at least 1 and bound_at in [1, 200], got {splits}, {bound_at}")
        self.cells = cells
        self.splits = int(splits)
        self.bound_at = int(bound_at)
        self.use_children = bool(children)
        system = bounds.system
        top_point = np.concatenate([np.zeros(system.state_dim), np.asarray(system.beta_high, dtype=np.float64)])[None]
        top = float(bounds.candidate_controls(top_point, top_point, 1)[1][0])
        count = self.splits
        self.edges = [-top + 2 * top * k / count for k in range(count)] + [top]
        self._scale = count / (2 * top)
        self._box_low, self._box_high = cells.box_low.tolist(), cells.box_high.tolist()
        self._slack = [CELL_SLACK * max(abs(a), abs(b)) for a, b in zip(self._box_low, self._box_high, strict=True)]
        dims = len(self._box_low)
        self._offsets = [[(c >> i) & 1 for i in range(dims)] for c in range(1 << dims)]  # child c's halves
        self._verdicts: bytearray | None = None
        self.children: dict[int, int] = {}  # by pair slot: the bits of the proved children (CHILDREN pairs)
        self._context: tuple | None = None
        self.bounded = 0  # boxes bounded so far (a cell's, or one of its children's)

    def box(self, depth: int, index: list[int]) -> tuple[list[float], list[float]]:
        """The dyadic cell (depth, index) of the proof file's box, widened by CELL_SLACK of the box's
        magnitude, in floats (the numbers the bound is computed over and points are checked against)."""
        low, slack = self._box_low, self._slack
        steps = [(b - a) / 2.0**depth for a, b in zip(low, self._box_high, strict=True)]
        box_low = [a + i * s - e for a, i, s, e in zip(low, index, steps, slack, strict=True)]
        box_high = [a + (i + 1) * s + e for a, i, s, e in zip(low, index, steps, slack, strict=True)]
        return box_low, box_high

    def part(self, control: float) -> int:
        """The sub-interval k with e_k ≤ control ≤ e_{k+1} (−1: beyond [−U, U] or NaN)."""
        edges = self.edges
        if not (edges[0] <= control <= edges[-1]):
            return -1
        k = min(int((control - edges[0]) * self._scale), self.splits - 1)
        while k > 0 and control < edges[k]:
            k -= 1
        while k < self.splits - 1 and control > edges[k + 1]:
            k += 1
        return k

    def _bound_pair(self, row: int, k: int, depth: int, index: list[int], level: float, bound) -> tuple[int, int]:
        """Bound the pair over the whole cell and, where that fails, over each of its 2^d children
        (one call for all): its verdict and the proved children's bits."""
        low, high = self.box(depth, index)
        u_low, u_high = self.edges[k], self.edges[k + 1]
        self.bounded += 1
        if bound(np.array([low]), np.array([high]), u_low, u_high)[0] >= level:
            return PROVED, 0
        if not self.use_children:
            return NOT_PROVED, 0
        boxes = [self.box(depth + 1, [2 * i + h for i, h in zip(index, half, strict=True)]) for half in self._offsets]
        lower = bound(np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes]), u_low, u_high)
        self.bounded += len(boxes)
        bits = sum(1 << c for c, value in enumerate(lower.tolist()) if value >= level)
        return (CHILDREN, bits) if bits else (NOT_PROVED, 0)

    def proves(
        self, row: int, point: list[float], control: float, context: tuple, level: float, bound: SuccessorBound
    ) -> bool:
        """Whether a proved pair covers the state and β ``point`` (d floats) in cell ``row`` under
        ``control`` (the saturated control the env applies): ``control`` in sub-interval k, ``point``
        in the cell's box (or in a proved child's), and the pair (``row``, k) proved there, bounded
        now where this is its ``bound_at``-th meeting. ``context`` (δ, τ, dt, method: what the verdicts
        depend on besides the pair) empties the verdicts where it changed."""
        k = self.part(control)
        if k < 0:
            return False
        if context != self._context or self._verdicts is None:
            self._verdicts = bytearray(len(self.cells.depth) * self.splits)
            self.children = {}
            self._context = context
        depth, index = int(self.cells.depth[row]), self.cells.index[row].tolist()
        low, high = self.box(depth, index)
        if not all(a <= v <= b for v, a, b in zip(point, low, high, strict=True)):
            return False
        slot = row * self.splits + k
        found = self._verdicts[slot]
        if found == UNKNOWN or found >= MET:
            met = 1 if found == UNKNOWN else found - MET + 2  # meetings so far, this one included
            if met < self.bound_at:
                self._verdicts[slot] = MET + met - 1
                return False
            found, bits = self._bound_pair(row, k, depth, index, level, bound)
            self._verdicts[slot] = found
            if bits:
                self.children[slot] = bits
        if found != CHILDREN:
            return found == PROVED
        # the child whose half holds the point in every coordinate, then the point in its box
        half = [int(v >= 0.5 * (a + b)) for v, a, b in zip(point, low, high, strict=True)]
        if not (self.children[slot] >> sum(h << i for i, h in enumerate(half))) & 1:
            return False
        c_low, c_high = self.box(depth + 1, [2 * i + h for i, h in zip(index, half, strict=True)])
        return all(a <= v <= b for v, a, b in zip(point, c_low, c_high, strict=True))

    @property
    def memory_bytes(self) -> int:
        """The verdicts' bytes (cells × K once allocated, else 0), without the children's dict."""
        return 0 if self._verdicts is None else len(self._verdicts)
