"""The file of counterexample points a training run may hold V to (``TrainConfig.counterexamples``).

Each point is a state, its time-to-go τ, β and the outcome the model's own play reaches from there
(the lowest l still ahead of it); :mod:`filters.assurance.counterexamples` collects them from
contradicted rollouts. One .npz of plain arrays, written atomically, read without unpickling.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safe_envs.systems.base import ControlAffineSystem

__all__ = ["Counterexamples", "file_sha256"]

FIELDS = ("state", "tau", "params", "bound", "start")


@dataclass(frozen=True)
class Counterexamples:
    """Points along contradicted rollouts: states (M, n), τ (M,), β (M, p), the outcome ahead of
    each (M,), and the index of the sample its rollout started from (M,)."""

    state: np.ndarray
    tau: np.ndarray
    params: np.ndarray
    bound: np.ndarray
    start: np.ndarray

    def __len__(self) -> int:
        return len(self.tau)

    @classmethod
    def joined(cls, parts: list[Counterexamples], system: ControlAffineSystem) -> Counterexamples:
        """The points of every part, in order, as one (no parts: an empty set of ``system``'s shapes)."""
        if not parts:
            empty = np.empty(0)
            return cls(np.empty((0, system.state_dim)), empty, np.empty((0, system.beta_dim)), empty, np.empty(0, int))
        return cls(**{name: np.concatenate([getattr(part, name) for part in parts]) for name in FIELDS})

    def save(self, path: str | Path) -> Path:
        """Write them as one .npz, atomically (a temporary file renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=path.parent, suffix=".partial")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **{name: getattr(self, name) for name in FIELDS})
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path, system: ControlAffineSystem) -> Counterexamples:
        """Read a file written by :meth:`save` (no pickled objects) and check it against ``system``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"counterexamples file {path} does not exist")
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in FIELDS if name not in data]
            if missing:
                raise ValueError(f"counterexamples file {path} lacks {', '.join(missing)}")
            arrays = {name: np.asarray(data[name]) for name in FIELDS}
        count = len(arrays["tau"])
        expected = {
            "state": (count, system.state_dim),
            "tau": (count,),
            "params": (count, system.beta_dim),
            "bound": (count,),
            "start": (count,),
        }
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                raise ValueError(
                    f"counterexamples file {path}: {name} has shape {arrays[name].shape}, {system.name} needs {shape}"
                )
        if not all(np.isfinite(arrays[name]).all() for name in ("state", "tau", "params", "bound")):
            raise ValueError(f"counterexamples file {path} holds NaN or infinite values")
        if count and not (arrays["tau"].min() >= 0.0 and arrays["tau"].max() <= system.horizon + 1e-6):
            raise ValueError(f"counterexamples file {path}: τ must lie in [0, {system.horizon:g}]")
        return cls(**arrays)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes (what a training run records of its counterexamples)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
