"""Starting a run from a saved model's weights (``init_from``), e.g. to fine-tune a finished model.

The model must be of the run's scenario, system description (constants included) and network
shape, except that a model narrower than the run is grown into its width
(:meth:`ValueNetwork.widened`: the same V to start, the new units at zero), and that a time-marched
model may continue on another terminal model of the same horizon (the run's ``terminal_model``):
its own correction's weights are loaded on top of the run's terminal, e.g. after the terminal was
itself held to counterexamples, and the run records the terminal it replaced.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from filters.model.file_format import check_system, load_network, network_description, read_metadata, stored_description
from filters.model.network import ValueNetwork
from safe_envs.systems import ControlAffineSystem


def starting_network(
    directory: str | Path, system: ControlAffineSystem, network: ValueNetwork, device: torch.device
) -> tuple[ValueNetwork, dict[str, Any]]:
    """The saved model in ``directory`` (safetensors, hash-checked) as a network of ``network``'s
    width on ``device``, and what it records of its own training (the run's parent).

    Refuses, naming what differs, a model of another scenario, system description or network shape.
    """
    directory = Path(directory)
    metadata = read_metadata(directory)
    if metadata.get("scenario") != system.name:
        raise ValueError(
            f"init_from {directory}: the model is of {metadata.get('scenario')!r}, the run of {system.name!r}"
        )
    check_system(metadata, system, directory)
    theirs = stored_description(metadata.get("network", {}))
    mine = network_description(network)
    narrower = _check_shape(directory, theirs, mine)
    loaded = load_network(directory, metadata, system).to(device)
    if narrower:
        loaded = loaded.widened(network.hidden_width)
    parent = _parent_record(directory, metadata)
    if narrower:
        parent["widened_from_hidden_width"] = theirs["hidden_width"]
    if _terminal_hash(theirs) != _terminal_hash(mine):
        # the run takes the correction's weights alone (a terminal is no registered submodule), so
        # its V continues its own terminal
        parent["terminal_replaced"] = theirs.get("terminal_model")
    return loaded, parent


def _terminal_hash(description: dict[str, Any]) -> str | None:
    return (description.get("terminal_model") or {}).get("weights_sha256")


def _check_shape(directory: Path, theirs: dict[str, Any], mine: dict[str, Any]) -> bool:
    """Refuse a stored network whose description differs from the run's in anything but a
    narrower ``hidden_width`` or its terminal model's weights (one of the same horizon); returns
    whether it is narrower (and so is to be widened)."""
    # a terminal model is compared by its horizon: the paths are relative to different folders, and
    # another terminal of the same horizon may carry the correction on
    theirs, mine = ({**entry, "terminal_model": _terminal_horizon(entry)} for entry in (theirs, mine))
    differing = sorted(k for k in mine if k != "formula" and theirs.get(k) != mine[k])
    narrower = isinstance(theirs.get("hidden_width"), int) and theirs["hidden_width"] < mine["hidden_width"]
    if narrower:
        differing.remove("hidden_width")
    if differing:
        raise ValueError(
            f"init_from {directory}: the network differs from the run's in "
            + ", ".join(f"{k} ({theirs.get(k)!r} there, {mine[k]!r} here)" for k in differing)
            + " (only a wider hidden_width than the model's can be grown into)"
        )
    return narrower


def _terminal_horizon(description: dict[str, Any]) -> float | None:
    """The horizon of a description's terminal model (None: none)."""
    terminal = description.get("terminal_model")
    return None if not terminal else terminal.get("horizon")


def _parent_record(directory: Path, metadata: dict[str, Any]) -> dict[str, Any]:
    """What the run's model JSON records of the model it started from (and, nested, of that one's parent)."""
    training = metadata.get("training", {})
    return {
        "path": str(directory),
        "weights_sha256": metadata.get("weights_sha256"),
        "steps": training.get("steps"),
        "wall_clock_s": training.get("wall_clock_s"),
        "parent": metadata.get("initialised_from"),
    }
