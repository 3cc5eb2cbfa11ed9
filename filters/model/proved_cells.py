"""The proved cells of a value function's safe set: the file ``proved_cells.npz`` and its look-up.

:mod:`filters.assurance.prove` writes the file: a dyadic subdivision of a box over (x, β), each
proved cell [box_low + index · s, box_low + (index + 1) · s] with s = (box_high − box_low) / 2^depth,
and what was proved of it:

* :data:`OUTSIDE`: V < δ on the whole cell, so no state of S = {V ≥ δ} lies in it;
* :data:`SAFE`: the whole cell lies in S, no state of it collides, and under the filter's candidate
  ``control`` (−1, 0, +1: the control set's low vertex, centre, high vertex) every Euler successor
  of every state of the cell, against every disturbance, lies in S;
* :data:`INTO_S`: the same but for the first part: the cell is not proved to lie in S (it may hold
  states outside S, near S's boundary), yet every successor of every state of it lies in S.

* :data:`ANY_CONTROL`: like INTO_S, for *every* control of the control set (``control`` is 0, the
  centre candidate): a filter may let any action through in such a cell without a bound of its own.

SAFE, INTO_S and ANY_CONTROL cells prove the claim for the states of S they hold (:data:`PROVED_KINDS`).
The file keeps the unproved cells too.

A filter (:mod:`filters.assurance.verified_filter`) looks states up here. This module imports
only numpy and the standard library, so a filter on any layer may read the file.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FILE_NAME",
    "ANY_CONTROL",
    "INTO_S",
    "OUTSIDE",
    "PROVED_KINDS",
    "SAFE",
    "UNPROVED",
    "ProvedCells",
    "cell_keys",
    "write_npz_atomically",
]

FILE_NAME = "proved_cells.npz"
UNPROVED, OUTSIDE, SAFE, INTO_S, ANY_CONTROL = 0, 1, 2, 3, 4
#: the kinds whose cells carry a proved candidate (every kind from SAFE up: ``kind >= SAFE``)
PROVED_KINDS = (SAFE, INTO_S, ANY_CONTROL)
#: bits per coordinate of a cell's key (depth ≤ 15 keeps every index below 2¹⁵)
KEY_BITS = 15
#: a depth whose grid has at most this many cells gets a dense table of rows for :meth:`ProvedCells.lookup_one`
DENSE_CELLS = 1 << 22
#: a sparser depth with at most this many proved cells gets a dict from the packed key to the row
DICT_CELLS = 1 << 18


def cell_keys(index: np.ndarray) -> np.ndarray:
    """One int64 per cell (index (N, d) with d ≤ 4 coordinates below 2¹⁵)."""
    index = np.asarray(index, dtype=np.int64)
    keys = np.zeros(len(index), dtype=np.int64)
    for i in range(index.shape[1]):
        keys |= index[:, i] << (KEY_BITS * i)
    return keys


def write_npz_atomically(path: str | Path, **arrays: Any) -> Path:
    """``np.savez_compressed`` into a temporary file beside ``path``, then ``os.replace``: a reader
    never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp.npz", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            np.savez_compressed(stream, **arrays)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would outlive the replace
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return path


@dataclass
class ProvedCells:
    """Proved cells over a box of (x, β), and their look-up by state."""

    box_low: np.ndarray
    box_high: np.ndarray
    depth: np.ndarray  # (n,) int
    index: np.ndarray  # (n, d) int
    kind: np.ndarray  # (n,) OUTSIDE, SAFE, INTO_S or ANY_CONTROL
    control: np.ndarray  # (n,) the proved cells' candidate (−1, 0, +1); 0 for OUTSIDE and ANY_CONTROL cells
    level: float
    periodic_dims: tuple[int, ...] = ()
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.box_low = np.asarray(self.box_low, dtype=np.float64)
        self.box_high = np.asarray(self.box_high, dtype=np.float64)
        self.depth = np.asarray(self.depth, dtype=np.int64).reshape(-1)
        self.index = np.asarray(self.index, dtype=np.int64).reshape(len(self.depth), len(self.box_low))
        self.kind = np.asarray(self.kind, dtype=np.int64).reshape(-1)
        self.control = np.asarray(self.control, dtype=np.int64).reshape(-1)
        if not (len(self.kind) == len(self.control) == len(self.depth)):
            raise ValueError("depth, index, kind and control must describe the same cells")
        if len(self.depth) and (self.depth.max() > KEY_BITS or self.depth.min() < 0):
            raise ValueError(f"cell depths must lie in [0, {KEY_BITS}]")
        # per depth: the sorted keys and, in the same order, the cells' rows
        self._tables: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for depth in np.unique(self.depth):
            rows = np.flatnonzero(self.depth == depth)
            keys = cell_keys(self.index[rows])
            order = np.argsort(keys, kind="stable")
            self._tables[int(depth)] = (keys[order], rows[order])
        self._point_tables: list[tuple[int, Any]] | None = None  # built on the first lookup_one

    # ----- the file -------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, periodic_dims: tuple[int, ...] = ()) -> ProvedCells:
        with np.load(Path(path)) as data:
            arrays = {name: data[name] for name in data.files}
        known = {"box_low", "box_high", "depth", "index", "kind", "control", "level", "periodic_dims"}
        return cls(
            arrays["box_low"],
            arrays["box_high"],
            arrays["depth"],
            arrays["index"],
            arrays["kind"],
            arrays["control"],
            float(arrays["level"]),
            tuple(int(i) for i in arrays.get("periodic_dims", periodic_dims)),
            {name: value for name, value in arrays.items() if name not in known},
        )

    def save(self, path: str | Path) -> Path:
        """Write the cells (small integer dtypes, compressed), atomically."""
        index_dtype = np.uint8 if (self.index.max(initial=0) < 256) else np.uint16
        return write_npz_atomically(
            path,
            box_low=self.box_low,
            box_high=self.box_high,
            depth=self.depth.astype(np.uint8),
            index=self.index.astype(index_dtype),
            kind=self.kind.astype(np.uint8),
            control=self.control.astype(np.int8),
            level=np.float64(self.level),
            periodic_dims=np.asarray(self.periodic_dims, dtype=np.uint8),
            **self.extra,
        )

    # ----- geometry ---------------------------------------------------------------------------
    def cell_bounds(self, depth: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cells' boxes as float64 (N, d) (the exact cell up to the rounding of these few
        operations; a prover widens them outward itself)."""
        depth = np.asarray(depth, dtype=np.int64).reshape(-1, 1)
        step = (self.box_high - self.box_low) / np.exp2(depth)
        index = np.asarray(index, dtype=np.float64)
        return self.box_low + index * step, self.box_low + (index + 1) * step

    def volume_fraction(self, kind: int | None = None) -> float:
        """The share of the box's volume the cells (of ``kind``) cover."""
        chosen = self.depth if kind is None else self.depth[self.kind == kind]
        return float(np.sum(np.exp2(-len(self.box_low) * chosen.astype(np.float64))))

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """Points with their periodic coordinates brought into the box's period."""
        points = np.array(points, dtype=np.float64)
        for i in self.periodic_dims:
            period = self.box_high[i] - self.box_low[i]
            points[:, i] = self.box_low[i] + np.mod(points[:, i] - self.box_low[i], period)
        return points

    def lookup(self, points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points (N, d) of (x, β): (kind (N,): OUTSIDE, SAFE, INTO_S, ANY_CONTROL or UNPROVED where no proved cell
        holds the point, control (N,), row (N,): the cell's row, −1 where none). A point on a face
        shared by two cells gets one of them (both hold it: the cells are closed)."""
        points = self.wrap(np.atleast_2d(points))
        kind = np.full(len(points), UNPROVED, dtype=np.int64)
        control = np.zeros(len(points), dtype=np.int64)
        row = np.full(len(points), -1, dtype=np.int64)
        inside = np.all((points >= self.box_low) & (points <= self.box_high), axis=1)
        unit = (points - self.box_low) / (self.box_high - self.box_low)
        for depth, (keys, rows) in self._tables.items():
            # maximum/minimum, not clip: the same result, cheaper on the one-state path of a filter
            cells = np.minimum(np.maximum(np.floor(unit * 2**depth), 0), 2**depth - 1).astype(np.int64)
            wanted = cell_keys(np.where(inside[:, None], cells, 0))
            at = np.minimum(np.searchsorted(keys, wanted), max(len(keys) - 1, 0))
            found = inside & (row < 0) & (keys[at] == wanted) if len(keys) else np.zeros(len(points), bool)
            row[found] = rows[at[found]]
        held = row >= 0
        kind[held] = self.kind[row[held]]
        control[held] = self.control[row[held]]
        return kind, control, row

    def _one_point_tables(self) -> list[tuple[int, Any]]:
        """Per depth (ascending, as :meth:`lookup` searches them): a dense int32 array of rows (−1:
        none) indexed by Σ cell_i · 2^(depth · i) where the grid is small, else a dict from the
        packed key to the row, else the sorted keys and rows. The first row of a key wins, as in
        :meth:`lookup`."""
        if self._point_tables is None:
            dims, tables = len(self.box_low), []
            for depth, (keys, rows) in self._tables.items():
                first = np.unique(keys, return_index=True)[1]  # the first of equal keys (stable sort order)
                keys, rows = keys[first], rows[first]
                if (1 << (dims * depth)) <= DENSE_CELLS:
                    dense = np.full(1 << (dims * depth), -1, dtype=np.int32)
                    cells = self.index[rows]
                    dense[sum(cells[:, i] << (depth * i) for i in range(dims))] = rows
                    tables.append((depth, dense))
                elif len(keys) <= DICT_CELLS:
                    tables.append((depth, dict(zip(keys.tolist(), rows.tolist(), strict=True))))
                else:
                    tables.append((depth, (keys, rows)))
            self._point_tables = tables
            self._low_list, self._high_list = self.box_low.tolist(), self.box_high.tolist()
        return self._point_tables

    def lookup_one(self, point: Any) -> tuple[int, int, int]:
        """:meth:`lookup` of one point (d,) of (x, β) on Python floats: (kind, control, row) as
        ints, the same as :meth:`lookup`'s row for it at a fraction of its numpy calls' cost (a
        filter's per-step path)."""
        values = point.tolist() if isinstance(point, np.ndarray) else [float(v) for v in point]
        tables = self._one_point_tables()
        low, high = self._low_list, self._high_list
        for i in self.periodic_dims:
            values[i] = low[i] + (values[i] - low[i]) % (high[i] - low[i])
        if not all(a <= v <= b for v, a, b in zip(values, low, high, strict=True)):
            return UNPROVED, 0, -1
        unit = [(v - a) / (b - a) for v, a, b in zip(values, low, high, strict=True)]
        for depth, table in tables:
            top = 2**depth - 1
            cells = [min(max(math.floor(u * 2**depth), 0), top) for u in unit]
            if isinstance(table, np.ndarray):
                row = int(table[sum(c << (depth * i) for i, c in enumerate(cells))])
            else:
                key = sum(c << (KEY_BITS * i) for i, c in enumerate(cells))
                if isinstance(table, dict):
                    row = table.get(key, -1)
                else:
                    keys, rows = table
                    at = min(int(np.searchsorted(keys, key)), len(keys) - 1)
                    row = int(rows[at]) if len(keys) and int(keys[at]) == key else -1
            if row >= 0:
                return int(self.kind[row]), int(self.control[row]), row
        return UNPROVED, 0, -1

    @property
    def complete(self) -> bool:
        """Whether the cells cover the whole box (no unproved cell), up to rounding of the volume sum."""
        return math.isclose(self.volume_fraction(), 1.0, rel_tol=0, abs_tol=1e-12)
