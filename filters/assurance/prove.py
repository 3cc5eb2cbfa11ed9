"""A deterministic proof, cell by cell, that the filter keeps the state in S = {(x, β) : V(x; β) ≥ δ}.

    python -m filters.assurance.prove air3d [--min-depth 5] [--max-depth 5] [--budget S] [--resume]

The claim, for the model's box of (x, β) and V at the model's horizon: (1) for every state of S
some candidate control of the filter (the control set's low vertex, centre or high vertex) keeps
the env's explicit Euler successor (step ``dt``, β held constant) inside S (2) for every
disturbance of the disturbance set, and (3) no state of S collides. A filter that always applies
such a candidate then keeps the state in S, and so out of collision, forever.

The box is cut into a dyadic subdivision, and each cell is proved outside S, or proved to map into
S under a candidate (:mod:`filters.assurance.cell_proofs`), or split into its 16 children down to
``--max-depth`` (:mod:`filters.assurance.proof_search`, resumable from its checkpoint); what is
left is unproved. The bounds are :mod:`filters.model.bounds`' (CROWN-style linear bounds ∩ IBP by
default), for the exact real function of the folded float64 weights, rounded outward. The cells
run on the assurance backends (:mod:`filters.assurance.backend`), a chunk of cells per task.

The file (default: ``proved_cells.npz`` in the model's folder) holds the proved cells
(:class:`filters.model.proved_cells.ProvedCells`), the unproved ones, δ, and the proved share of
S's volume, estimated from uniform samples of the box (:mod:`filters.assurance.proof_checks`, which
also searches S's boundary for counterexamples to claim (1)).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments, using_backend
from filters.assurance.cell_proofs import ProofSettings, classify_cells, interval_network
from filters.assurance.proof_checks import (
    Counterexamples,
    depth_estimate,
    find_counterexamples,
    proof_settings,
    proved_share,
)
from filters.assurance.proof_search import BUDGET, LEAVES_BOX, LOOSE, OPEN, SearchState, search
from filters.model.proved_cells import ANY_CONTROL, FILE_NAME, INTO_S, OUTSIDE, SAFE, ProvedCells, cell_keys
from filters.model.value_function import ValueFunction

__all__ = [
    "CHUNK_CELLS",
    "Counterexamples",
    "ProofResult",
    "ProofSettings",
    "checkpoint_path",
    "classify_cells",
    "depth_estimate",
    "find_counterexamples",
    "interval_network",
    "main",
    "prove",
    "proved_share",
]

#: cells per backend task
CHUNK_CELLS = 128


@dataclass
class ProofResult:
    """The outcome of :func:`prove`."""

    cells: ProvedCells
    unproved_depth: np.ndarray
    unproved_index: np.ndarray
    unproved_reason: np.ndarray
    settings: ProofSettings
    max_depth: int
    seconds: float
    cells_bounded: int
    cells_examined: int
    budget_exhausted: bool
    cpu_seconds: float = float("nan")
    proved_share: float = float("nan")
    proved_share_error: float = float("nan")
    safe_set_fraction: float = float("nan")
    examined_proved_share: float = float("nan")
    share_samples: int = 0
    counterexamples: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    boundary_states: int = 0
    largest_shortfall: float = 0.0

    @property
    def complete(self) -> bool:
        """Whether every cell of the box is proved (then the claim holds on the whole box)."""
        return len(self.unproved_depth) == 0

    def summary(self) -> str:
        cells = self.cells
        lines = [
            f"level δ = {self.settings.level:.6g}, dt = {self.settings.dt:g} s, τ = {self.settings.tau:g} s, "
            f"bounds: {self.settings.method}, depths ≤ {self.max_depth}",
            f"proved cells: {int(np.sum(cells.kind == ANY_CONTROL))} into S under every control "
            f"({cells.volume_fraction(ANY_CONTROL):.4%} of the box), {int(np.sum(cells.kind == INTO_S))} into S "
            f"under a candidate ({cells.volume_fraction(INTO_S):.4%}), {int(np.sum(cells.kind == SAFE))} safe "
            f"({cells.volume_fraction(SAFE):.4%}), {int(np.sum(cells.kind == OUTSIDE))} outside S "
            f"({cells.volume_fraction(OUTSIDE):.4%})",
            f"unproved cells: {len(self.unproved_depth)} "
            f"(loose bounds {int(np.sum(self.unproved_reason == LOOSE))}, successors leave the box "
            f"{int(np.sum(self.unproved_reason == LEAVES_BOX))}, not split in the budget "
            f"{int(np.sum(self.unproved_reason == BUDGET))}, examined in this stage but not split "
            f"{int(np.sum(self.unproved_reason == OPEN))})",
            f"proved share of S's volume: {self.proved_share:.4%} ± {self.proved_share_error:.2%} "
            f"(S = {self.safe_set_fraction:.2%} of the box, {self.share_samples} samples); "
            f"outside the cells not yet examined: {self.examined_proved_share:.2%}",
            f"cells examined {self.cells_examined}, network bounds {self.cells_bounded}, "
            f"{self.seconds:.1f} s wall, {self.cpu_seconds:.1f} s CPU of this process",
            "claim proved on the whole box of the proof: " + ("yes" if self.complete else "no"),
        ]
        if len(self.counterexamples):
            lines.append(
                f"counterexamples to claim (1): {len(self.counterexamples)} of {self.boundary_states} states "
                "examined at S's boundary, from which none of 21 controls (the 3 candidates among them) keeps "
                f"every successor in S (shortfall up to {self.largest_shortfall:.2e}): no bound can prove the claim "
                "there for this model and δ"
            )
        return "\n".join(lines)

    def save(self, path: str | Path) -> Path:
        """Write the npz (atomically): the proved cells, the unproved ones, δ and the share."""
        cells = self.cells
        index_dtype = np.uint8 if self.max_depth <= 8 else np.uint16
        extra = {
            "unproved_depth": self.unproved_depth.astype(np.uint8),
            "unproved_index": self.unproved_index.astype(index_dtype),
            "unproved_reason": self.unproved_reason.astype(np.uint8),
            "dt": np.float64(self.settings.dt),
            "tau": np.float64(self.settings.tau),
            "method": np.array(self.settings.method),
            "max_depth": np.uint8(self.max_depth),
            "proved_share": np.float64(self.proved_share),
            "proved_share_error": np.float64(self.proved_share_error),
            "safe_set_fraction": np.float64(self.safe_set_fraction),
            "examined_proved_share": np.float64(self.examined_proved_share),
            "share_samples": np.int64(self.share_samples),
            "seconds": np.float64(self.seconds),
            "cpu_seconds": np.float64(self.cpu_seconds),
            "complete": np.bool_(self.complete),
            "budget_exhausted": np.bool_(self.budget_exhausted),
            "counterexamples": np.asarray(self.counterexamples, dtype=np.float64),
            "boundary_states": np.int64(self.boundary_states),
            "largest_shortfall": np.float64(self.largest_shortfall),
        }
        extra.update({k: v for k, v in cells.extra.items() if k not in extra})
        saved = ProvedCells(
            cells.box_low,
            cells.box_high,
            cells.depth,
            cells.index,
            cells.kind,
            cells.control,
            cells.level,
            cells.periodic_dims,
            extra,
        )
        return saved.save(path)


def checkpoint_path(out: str | Path) -> Path:
    """The search's checkpoint beside the proof file ``out``."""
    out = Path(out)
    return out.with_name(out.stem + ".checkpoint.npz")


def _fingerprint(vf: ValueFunction, settings: ProofSettings, min_depth: int, max_depth: int, seed: int) -> dict:
    """What a checkpoint must have been made with to be resumed."""
    return {
        "settings": np.array([settings.level, settings.dt, settings.tau, *settings.box_low, *settings.box_high]),
        "method": np.array(settings.method),
        "depths": np.array([min_depth, max_depth, seed]),
        "weights": np.array(str(vf.metadata.get("weights_sha256", ""))),
    }


def _unexamined(result: ProofResult) -> ProvedCells:
    """The cells a stopped search never examined (reason BUDGET), as cells to look states up in."""
    rows = result.unproved_reason == BUDGET
    cells = result.cells
    return ProvedCells(
        cells.box_low, cells.box_high, result.unproved_depth[rows], result.unproved_index[rows],
        np.full(int(rows.sum()), BUDGET), np.zeros(int(rows.sum())), cells.level,
    )  # fmt: skip


def _sorted_cells(depth: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Rows in (depth, position) order: the file's arrays then compress well."""
    return np.lexsort((cell_keys(index), depth))


def _result(vf: ValueFunction, settings: ProofSettings, state: SearchState, max_depth: int, exhausted: bool):
    """The proof result of a search state (the unfinished cells filed as unproved, reason BUDGET
    or OPEN)."""
    depth, index = state.joined(state.proved, "depth"), state.joined(state.proved, "index")
    rows = _sorted_cells(depth, index)
    left_depth, left_index, left_reason = state.unfinished()
    open_depth = np.concatenate([state.joined(state.unproved, "depth"), left_depth])
    open_index = np.concatenate([state.joined(state.unproved, "index"), left_index])
    reason = np.concatenate([state.joined(state.unproved, "reason"), left_reason])
    open_rows = _sorted_cells(open_depth, open_index)
    system = vf.system
    cells = ProvedCells(
        np.asarray(settings.box_low),
        np.asarray(settings.box_high),
        depth[rows],
        index[rows],
        state.joined(state.proved, "kind")[rows],
        state.joined(state.proved, "control")[rows],
        settings.level,
        tuple(int(i) for i in system.periodic_dims),
        {"weights_sha256": np.array(str(vf.metadata.get("weights_sha256", ""))), "dt": np.float64(settings.dt)},
    )
    return ProofResult(
        cells, open_depth[open_rows], open_index[open_rows], reason[open_rows], settings, max_depth,
        state.wall_seconds, state.bounded, state.examined, exhausted, state.cpu_seconds,
    )  # fmt: skip


def prove(
    vf: ValueFunction,
    *,
    level: float | None = None,
    dt: float | None = None,
    min_depth: int = 5,
    max_depth: int = 5,
    method: str = "crown",
    budget_s: float | None = None,
    backend: str | Backend | None = None,
    address: str | None = None,
    chunk_cells: int = CHUNK_CELLS,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    share_samples: int = 100_000,
    counterexample_samples: int = 0,
    seed: int = 0,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
) -> ProofResult:
    """Prove the cells of the box (default: the model's box of (x, β)) by branch and bound, from
    every cell at ``min_depth`` down to ``max_depth`` (coarser cells' bounds are vacuous for the
    shipped models: starting deeper costs nothing).

    ``level``: δ (default: the model's certified level); ``dt``: the Euler step (default: the env's).
    ``budget_s`` stops the search after the round that passes it (the parents not yet split are
    unproved, reason BUDGET; :mod:`filters.assurance.proof_search`). ``checkpoint``: a file the
    search state is written to as it goes; ``resume``: go on from it (it must exist, and have been
    made with the same settings, depths, seed and weights).
    """
    if not 0 <= min_depth <= max_depth <= 15:
        raise ValueError(f"need 0 ≤ min_depth ≤ max_depth ≤ 15, got {min_depth} and {max_depth}")
    settings = proof_settings(vf, level=level, dt=dt, method=method, box=box)
    interval_network(vf, settings.tau)  # fail early on a network the bounds cannot read
    fingerprint = _fingerprint(vf, settings, min_depth, max_depth, seed)
    dims = len(settings.box_low)
    if resume:
        if checkpoint is None or not Path(checkpoint).is_file():
            raise ValueError(f"nothing to resume: no checkpoint at {checkpoint}")
        state = SearchState.load(checkpoint, fingerprint)
    else:
        state = SearchState.start(min_depth, dims, seed)
    save = None if checkpoint is None else (lambda s: s.save(checkpoint, fingerprint))
    with using_backend(backend, address) as runner:
        exhausted = search(
            vf, settings, state, runner, max_depth=max_depth, seed=seed, chunk_cells=chunk_cells,
            budget_s=budget_s, checkpoint=save, progress=progress,
        )  # fmt: skip
    result = _result(vf, settings, state, max_depth, exhausted)
    if share_samples:
        share, error, fraction, within = proved_share(
            vf, result.cells, settings.tau, share_samples, seed, _unexamined(result)
        )
        result.proved_share, result.proved_share_error, result.safe_set_fraction = share, error, fraction
        result.examined_proved_share, result.share_samples = within, share_samples
    if counterexample_samples:
        box_arrays = (np.asarray(settings.box_low), np.asarray(settings.box_high))
        found = find_counterexamples(vf, settings.level, settings.dt, counterexample_samples, seed, box=box_arrays)
        result.counterexamples, result.boundary_states = found.states, found.boundary_states
        result.largest_shortfall = float(found.shortfall.max(initial=0.0))
    return result


# ----- the command --------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m filters.assurance.prove",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("scenario", help="the scenario whose model to prove (air3d)")
    parser.add_argument("--model", default=None, help=MODEL_HELP)
    parser.add_argument("--level", type=float, default=None, help="δ (default: the model's certified level)")
    parser.add_argument("--dt", type=float, default=None, help="the Euler step (default: the env's)")
    parser.add_argument("--min-depth", type=int, default=5, help="the depth the search starts at (default 5)")
    parser.add_argument("--max-depth", type=int, default=5, help="the deepest cells (default 5)")
    parser.add_argument("--method", choices=("crown", "mean_value", "ibp"), default="crown")
    parser.add_argument("--budget", type=float, default=None, help="stop after this many seconds (the rest unproved)")
    parser.add_argument("--out", default=None, help=f"the npz (default: {FILE_NAME} in the model's folder)")
    parser.add_argument(
        "--resume", action="store_true", help="go on from the checkpoint (--checkpoint) of a stopped run"
    )
    parser.add_argument(
        "--checkpoint", default=None, help="the search's checkpoint (default: OUT.checkpoint.npz beside --out)"
    )
    parser.add_argument("--share-samples", type=int, default=100_000, help="samples for the proved share of S")
    parser.add_argument(
        "--counterexamples", type=int, default=100_000, help="pairs for the counterexample search (0: none)"
    )
    parser.add_argument(
        "--estimate", type=int, default=0, help="instead of proving: classify the cells of N sampled states per depth"
    )
    parser.add_argument("--seed", type=int, default=0)
    add_backend_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    vf = model_from_arguments(parser, args.scenario, args.model)
    if args.estimate:
        rows = depth_estimate(
            vf,
            level=args.level,
            dt=args.dt,
            depths=tuple(range(args.min_depth, args.max_depth + 1)),
            points=args.estimate,
            method=args.method,
            seed=args.seed,
        )
        print("depth  width(x1)  proved share of S  undecided share of box  cells examined  s/cell  CPU s")
        for row in rows:
            print(
                f"{row['depth']:5d}  {row['cell_width_x1']:9.2e}  {row['proved_share_of_S']:17.3f}  "
                f"{row['undecided_share_of_box']:22.3f}  {row['cells_examined']:14.3e}  "
                f"{row['seconds_per_cell']:6.4f}  {row['cpu_seconds']:9.3e}"
            )
        return
    out = Path(args.out) if args.out else Path(vf.directory) / FILE_NAME
    checkpoint = Path(args.checkpoint) if args.checkpoint else checkpoint_path(out)
    backend = backend_from_arguments(parser, args)
    with backend:
        result = prove(
            vf,
            level=args.level,
            dt=args.dt,
            max_depth=args.max_depth,
            min_depth=args.min_depth,
            method=args.method,
            budget_s=args.budget,
            backend=backend,
            share_samples=args.share_samples,
            counterexample_samples=args.counterexamples,
            seed=args.seed,
            checkpoint=checkpoint,
            resume=args.resume,
            progress=sys.stderr.isatty(),
        )
    result.save(out)
    print(result.summary())
    print(f"written: {out} (checkpoint: {checkpoint}; --resume goes on from it)")


if __name__ == "__main__":
    main()
