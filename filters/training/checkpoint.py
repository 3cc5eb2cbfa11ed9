"""What a run keeps in its folder to resume: ``checkpoint.pt`` and the ``losses.csv`` log.

The checkpoint holds everything the next step depends on (weights, optimiser, random generators,
one sampler state per rank of a data-parallel run, the residual-focus points), so a
killed-and-resumed run ends with the same weights as an uninterrupted one. It is written
atomically and read with ``weights_only=True``. A resumed run must be the run the checkpoint
began: :func:`changed_training_fields` is that rule.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import torch

from filters.training.settings import RESUME_MAY_SET
from safe_envs.systems import ControlAffineSystem

CHECKPOINT_FILE = "checkpoint.pt"
CHECKPOINT_KEYS = ("config", "step", "elapsed", "model", "optimizer", "generator", "torch_rng")
LOG_FILE = "losses.csv"
LOG_HEADER = ["step", "loss", "learning_rate", "tau_max", "elapsed_s", "samples_per_s"]


def atomic_torch_save(payload: dict, path: Path) -> None:
    """Write a checkpoint so that a kill mid-write never leaves a corrupt file behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as handle:
        torch.save(payload, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint's contents, on the CPU, loaded with ``weights_only=True`` (nothing is unpickled).

    Raises FileNotFoundError where there is none and ValueError, naming the file, where it is
    truncated, corrupt or not a training checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint to resume from at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated zip, garbage, pickled objects: all unreadable here
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {error}") from error
    if not isinstance(payload, dict) or not isinstance(payload.get("config"), dict):
        raise ValueError(f"checkpoint {path} is corrupt or not a training checkpoint")
    missing = [key for key in CHECKPOINT_KEYS if key not in payload]
    if missing:
        raise ValueError(f"checkpoint {path} is corrupt or not a training checkpoint: it lacks {missing}")
    focus = payload.get("focus")
    if focus is not None and not (
        isinstance(focus, (list, tuple)) and len(focus) == 3 and all(isinstance(t, torch.Tensor) for t in focus)
    ):
        raise ValueError(f"checkpoint {path} is corrupt: its residual-focus points are not three tensors")
    world_size = payload.get("world_size", 1)
    if isinstance(world_size, bool) or not isinstance(world_size, int) or world_size < 1:
        raise ValueError(f"checkpoint {path} is corrupt: its world size {world_size!r} is not a count of ranks")
    generators = payload.get("rank_generators")
    if generators is not None and not (
        isinstance(generators, (list, tuple))
        and len(generators) == world_size
        and all(isinstance(t, torch.Tensor) for t in generators)
    ):
        raise ValueError(
            f"checkpoint {path} is corrupt: it does not hold one sampler state for each of its {world_size} ranks"
        )
    return payload


def changed_training_fields(saved: Mapping[str, Any], asked: Mapping[str, Any]) -> list[str]:
    """The fields of ``asked`` whose values would make it another run than ``saved``: those that
    differ, other than those in :data:`~filters.training.settings.RESUME_MAY_SET` (the session's
    settings, and the paths of files the caller compares by content), in ``asked``'s order; a field
    ``saved`` lacks differs."""
    return [name for name, value in asked.items() if name not in RESUME_MAY_SET and saved.get(name) != value]


def description_record(system: ControlAffineSystem) -> dict[str, Any]:
    """The system's description as the checkpoint stores it (through JSON, so tuples read as lists)."""
    return json.loads(json.dumps(system.describe()))


def changed_description_keys(recorded: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """What differs between two system descriptions: the keys, then ``constant NAME`` for each constant."""
    constants_there, constants_here = recorded.get("constants", {}), current["constants"]
    keys = sorted(
        key for key in set(recorded) | set(current) if key != "constants" and recorded.get(key) != current.get(key)
    )
    constants = sorted(
        f"constant {name}"
        for name in set(constants_there) | set(constants_here)
        if constants_there.get(name) != constants_here.get(name)
    )
    return keys + constants


def trim_log(path: Path, step: int) -> None:
    """Keep only the complete rows of ``losses.csv`` up to ``step`` (what a resumed run will not redo)."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    kept = [LOG_HEADER]
    for row in rows[1:]:
        try:
            if len(row) == len(LOG_HEADER) and int(row[0]) <= step:
                kept.append(row)
        except ValueError:
            continue  # a row cut short by a kill
    partial = path.with_name(path.name + ".partial")
    with open(partial, "w", newline="") as handle:
        csv.writer(handle).writerows(kept)
    os.replace(partial, path)


def open_loss_log(path: Path, step: int) -> tuple[IO[str], Any]:
    """``losses.csv`` opened for the rows after ``step``, and a CSV writer on it: a new log with its
    header at step 0 (or when there is none), else the old one without the rows past ``step``,
    which the killed session logged and the resumed one redoes."""
    new_log = not path.exists() or step == 0
    if not new_log:
        trim_log(path, step)
    handle = open(path, "w" if new_log else "a", newline="")
    writer = csv.writer(handle)
    if new_log:
        writer.writerow(LOG_HEADER)
    return handle, writer
