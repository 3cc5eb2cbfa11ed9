"""The branch and bound over dyadic cells, resumable from a checkpoint.

The search runs in stages. A stage holds *parents*: cells of one depth whose 2^d children are to
be classified (:func:`filters.assurance.cell_proofs.classify_cells`), in a seeded random order of
the parents, a round of them at a time on the backend. The first stage's parents are every cell
at ``min_depth − 1`` (or the box itself, unsplit, for ``min_depth`` 0); the children left open by
one stage are the parents of the next, down to ``max_depth``, whose open cells are unproved. A
budget stops the search between rounds: the parents of the current stage not yet split are then
unproved at their own depth (reason :data:`BUDGET`), and a stopped run has split a uniform random
sample of them.

The whole state of the search (the stage, the proved and unproved cells so far, the counters) is
written to a checkpoint file every ``checkpoint_s`` seconds and when the search stops, so that a
later call with ``resume=True`` (``--resume``) goes on where it stopped, to the same answer.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from filters.assurance.cell_proofs import ProofSettings, classify_cells
from filters.model.proved_cells import UNPROVED, write_npz_atomically

__all__ = ["BUDGET", "LEAVES_BOX", "LOOSE", "OPEN", "SearchState", "children", "grid", "search", "stage_order"]

#: unproved reasons: the bounds straddle δ; a hopeful candidate's successors leave the box (or
#: may collide); the budget ran out before the cell was split (a parent of the current stage:
#: left open by the stage before, or never examined in the first); examined in the current stage
#: and not proved, but the budget ran out before it was split
LOOSE, LEAVES_BOX, BUDGET, OPEN = 0, 1, 2, 3


def children(index: np.ndarray) -> np.ndarray:
    """The 2^d children (at depth + 1) of cells (N, d), each parent's children together."""
    d = index.shape[1]
    offsets = np.array(np.meshgrid(*([[0, 1]] * d), indexing="ij")).reshape(d, -1).T  # (2^d, d)
    return (2 * index[:, None, :] + offsets[None]).reshape(-1, d)


def grid(depth: int, dims: int) -> np.ndarray:
    """Every cell (2^(d·depth), d) at ``depth``."""
    return np.array(np.meshgrid(*([np.arange(2**depth)] * dims), indexing="ij")).reshape(dims, -1).T


@dataclass
class SearchState:
    """Where a search stands: what a checkpoint holds."""

    dims: int
    #: the current stage: parents (m, d) at ``parent_depth``, split into children unless ``split``
    #: is False (the box itself at depth 0, classified as it is); ``position`` parents done
    parent_depth: int
    parents: np.ndarray
    split: bool = True
    position: int = 0
    #: the children of this stage examined and left open (to be split by the next stage)
    opened: list[np.ndarray] = field(default_factory=list)
    proved: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in PROVED_FIELDS})
    unproved: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in UNPROVED_FIELDS})
    bounded: int = 0
    examined: int = 0
    cpu_seconds: float = 0.0
    wall_seconds: float = 0.0
    done: bool = False

    @classmethod
    def start(cls, min_depth: int, dims: int, seed: int) -> SearchState:
        if min_depth == 0:
            return cls(dims, 0, np.zeros((1, dims), dtype=np.int64), split=False)
        parents = grid(min_depth - 1, dims)
        return cls(dims, min_depth - 1, parents[stage_order(seed, min_depth - 1, len(parents))])

    @property
    def child_depth(self) -> int:
        return self.parent_depth + 1 if self.split else self.parent_depth

    def joined(self, part: dict[str, list[np.ndarray]], name: str) -> np.ndarray:
        arrays = part[name]
        width = (self.dims,) if name == "index" else ()
        return np.concatenate(arrays).astype(np.int64) if arrays else np.zeros((0, *width), dtype=np.int64)

    def unfinished(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What a stopped search leaves unproved for want of time, as (depth (k,), index (k, d),
        reason (k,)): the current stage's parents not yet split (BUDGET: their children were never
        examined), and its children examined, not proved and not yet split (OPEN)."""
        if self.done:
            return np.zeros(0, dtype=np.int64), np.zeros((0, self.dims), dtype=np.int64), np.zeros(0, dtype=np.int64)
        rest = self.parents[self.position :]
        opened = np.concatenate(self.opened) if self.opened else np.zeros((0, self.dims), dtype=np.int64)
        depth = np.concatenate([np.full(len(rest), self.parent_depth), np.full(len(opened), self.child_depth)])
        reason = np.concatenate([np.full(len(rest), BUDGET), np.full(len(opened), OPEN)])
        return depth.astype(np.int64), np.concatenate([rest, opened]).astype(np.int64), reason

    def add_unproved(self, depth: int, index: np.ndarray, reason: np.ndarray | int) -> None:
        self.unproved["depth"].append(np.full(len(index), depth))
        self.unproved["index"].append(index)
        self.unproved["reason"].append(np.broadcast_to(np.asarray(reason), (len(index),)).copy())

    # ----- the checkpoint ---------------------------------------------------------------------
    def save(self, path: str | Path, fingerprint: dict[str, np.ndarray]) -> Path:
        arrays = {f"proved_{k}": self.joined(self.proved, k) for k in PROVED_FIELDS}
        arrays |= {f"unproved_{k}": self.joined(self.unproved, k) for k in UNPROVED_FIELDS}
        opened = np.concatenate(self.opened) if self.opened else np.zeros((0, self.dims), dtype=np.int64)
        return write_npz_atomically(
            path,
            **arrays,
            **{f"fingerprint_{k}": v for k, v in fingerprint.items()},
            parents=self.parents.astype(np.uint16),
            opened=opened.astype(np.uint16),
            numbers=np.array([self.dims, self.parent_depth, self.split, self.position, self.bounded, self.examined]),
            seconds=np.array([self.cpu_seconds, self.wall_seconds]),
            done=np.bool_(self.done),
        )

    @classmethod
    def load(cls, path: str | Path, fingerprint: dict[str, np.ndarray]) -> SearchState:
        with np.load(Path(path)) as data:
            for key, value in fingerprint.items():
                if not np.array_equal(data[f"fingerprint_{key}"], value):
                    raise ValueError(f"the checkpoint {path} was made with another {key}: start afresh")
            dims, parent_depth, split, position, bounded, examined = (int(v) for v in data["numbers"])
            state = cls(dims, parent_depth, data["parents"].astype(np.int64), bool(split), position)
            state.opened = [data["opened"].astype(np.int64)]
            state.proved = {k: [data[f"proved_{k}"].astype(np.int64)] for k in PROVED_FIELDS}
            state.unproved = {k: [data[f"unproved_{k}"].astype(np.int64)] for k in UNPROVED_FIELDS}
            state.bounded, state.examined = bounded, examined
            state.cpu_seconds, state.wall_seconds = (float(v) for v in data["seconds"])
            state.done = bool(data["done"])
        return state


PROVED_FIELDS = ("depth", "index", "kind", "control")
UNPROVED_FIELDS = ("depth", "index", "reason")


def _record(state: SearchState, depth: int, cells: np.ndarray, result: dict, max_depth: int) -> None:
    """File one chunk's classification into the state."""
    status = result["status"]
    done = status != UNPROVED
    state.examined += len(cells)
    state.bounded += int(result["bounded"])
    state.proved["depth"].append(np.full(int(done.sum()), depth))
    state.proved["index"].append(cells[done])
    state.proved["kind"].append(status[done].astype(np.int64))
    state.proved["control"].append(result["control"][done].astype(np.int64))
    open_cells = cells[~done]
    if depth < max_depth:
        state.opened.append(open_cells)
    else:
        state.add_unproved(depth, open_cells, np.where(result["leaves_box"][~done], LEAVES_BOX, LOOSE))


def stage_order(seed: int, depth: int, count: int) -> np.ndarray:
    """The order in which a stage splits its ``count`` parents at ``depth``: a permutation keyed by
    (seed, depth) alone, so that a resumed search splits them in the same order."""
    return np.random.default_rng([seed, depth]).permutation(count)


def _next_stage(state: SearchState, seed: int) -> None:
    """The open children of the finished stage become the next stage's parents (or none are left)."""
    opened = np.concatenate(state.opened) if state.opened else np.zeros((0, state.dims), dtype=np.int64)
    state.parent_depth, state.split = state.child_depth, True
    state.parents, state.position, state.opened = opened[stage_order(seed, state.parent_depth, len(opened))], 0, []
    state.done = not len(opened)


def search(
    vf,
    settings: ProofSettings,
    state: SearchState,
    runner,
    *,
    max_depth: int,
    seed: int,
    chunk_cells: int,
    budget_s: float | None = None,
    checkpoint: Callable[[SearchState], object] | None = None,
    checkpoint_s: float = 60.0,
    progress: bool = False,
) -> bool:
    """Run the search from ``state`` (changed in place) until it is done or the budget is spent;
    returns whether the budget stopped it (:meth:`SearchState.unfinished` then lists what is left)."""
    started, cpu_started = time.perf_counter(), time.process_time()
    last_checkpoint = started
    wall0, cpu0 = state.wall_seconds, state.cpu_seconds
    workers = runner.cpus() if callable(getattr(runner, "cpus", None)) else 1
    per_round = max(1, chunk_cells * max(1, int(workers)) * 4 // (2**state.dims if state.split else 1))
    exhausted = False
    while not state.done:
        while state.position < len(state.parents):
            if budget_s is not None and time.perf_counter() - started > budget_s:
                exhausted = True
                break
            part = state.parents[state.position : state.position + per_round]
            cells = children(part) if state.split else part
            depth = state.child_depth
            chunks = [(depth, cells[i : i + chunk_cells]) for i in range(0, len(cells), chunk_cells)]
            desc = f"depth {depth}, parents {state.position}/{len(state.parents)}" if progress else None
            results = runner.map(classify_cells, vf, settings, chunks, sizes=[len(c[1]) for c in chunks], desc=desc)
            for (_, chunk), result in zip(chunks, results, strict=True):
                _record(state, depth, chunk, result, max_depth)
            state.position += len(part)
            state.wall_seconds = wall0 + time.perf_counter() - started
            state.cpu_seconds = cpu0 + time.process_time() - cpu_started
            if checkpoint is not None and time.perf_counter() - last_checkpoint > checkpoint_s:
                checkpoint(state)
                last_checkpoint = time.perf_counter()
        if exhausted:
            break
        _next_stage(state, seed)
    state.wall_seconds = wall0 + time.perf_counter() - started
    state.cpu_seconds = cpu0 + time.process_time() - cpu_started
    if checkpoint is not None:
        checkpoint(state)
    return exhausted
