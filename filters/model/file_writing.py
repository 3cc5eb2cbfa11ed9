"""Writing a model folder: its weights, its JSON, and later entries merged into the JSON.

Writes are atomic (a temporary file and a rename), so a reader never sees half a file, and the
weights go first, so that the JSON that names their hash never precedes them. A network that
continues a terminal model (time-marching, see ValueNetwork) records it in
``network.terminal_model``: its folder relative to the model's, its weights' SHA-256 and its
horizon (:func:`terminal_record`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from filters.model.file_schema import (
    FORMAT_VERSION,
    MARCHED_FORMULA,
    METADATA_FILE,
    NETWORK_TYPE,
    PLAIN_FORMULA,
    WEIGHTS_FILE,
    sha256_of,
)

if TYPE_CHECKING:
    from filters.model.network import ValueNetwork


def write_json_atomic(path: Path, payload: dict[str, Any]) -> None:
    """Write JSON through a temporary file and a rename, so readers never see half a file."""
    partial = path.with_name(path.name + ".partial")
    with open(partial, "w") as handle:
        json.dump(payload, handle, indent=2, sort_keys=False)
        handle.write("\n")
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


def network_description(network: ValueNetwork, directory: str | Path | None = None) -> dict[str, Any]:
    """The ``network`` entry of a model's JSON: enough to rebuild the network. A network with a
    terminal model records it (:func:`terminal_record`, its path relative to ``directory``, the
    folder the model is written to; absolute where that is not given)."""
    description = {
        "type": NETWORK_TYPE,
        "input_dim": network.input_dim,
        "hidden_width": network.hidden_width,
        "hidden_layers": network.hidden_layers,
        "omega0": network.omega0,
        "value_scale": network.value_scale,
        "param_encoding": network.param_encoding,
        "formula": PLAIN_FORMULA if network.terminal is None else MARCHED_FORMULA,
    }
    if network.terminal is not None:
        description["terminal_model"] = terminal_record(network, directory)
    return description


def terminal_record(network: ValueNetwork, directory: str | Path | None = None) -> dict[str, Any]:
    """``network.terminal_model`` for a network whose terminal model was built by
    :func:`~filters.model.file_reading.load_terminal` (which notes the terminal's folder and hash
    on it): the folder relative to ``directory``, the hash and T1."""
    source = getattr(network.terminal, "source", None)
    if source is None:
        raise ValueError("the network's terminal model was not loaded from a model folder (load_terminal): no record")
    folder, sha256 = source
    path = Path(os.path.relpath(folder, Path(directory).resolve())) if directory is not None else folder
    return {"path": path.as_posix(), "weights_sha256": sha256, "horizon": network.terminal_horizon}


def save_model(directory: str | Path, network: ValueNetwork, metadata: dict[str, Any]) -> Path:
    """Write a model folder atomically: weights first, then the JSON that names their hash."""
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS_FILE
    partial = weights.with_name(weights.name + ".partial")
    tensors = {name: tensor.detach().cpu().contiguous() for name, tensor in network.state_dict().items()}
    save_file(tensors, str(partial), metadata={"scenario": network.system.name})
    os.replace(partial, weights)
    metadata = {"network": network_description(network, directory), **metadata}
    if network.terminal is not None:  # its terminal model's path, relative to this folder
        metadata["network"] = network_description(network, directory)
    metadata["format_version"] = FORMAT_VERSION
    metadata["weights_sha256"] = sha256_of(weights)
    write_json_atomic(directory / METADATA_FILE, metadata)
    return directory


def update_metadata(
    directory: str | Path, *, remove: tuple[str, ...] = (), merge: tuple[str, ...] = (), **entries: Any
) -> dict[str, Any]:
    """Merge entries (e.g. validation metrics) into a model's JSON, and drop the keys in ``remove``.

    An entry named in ``merge`` (a dict) is merged into the file's dict of that name as the file
    stands at the write, not replaced: two benchmarks that each add a section of ``validation``
    (the rollouts, the grid) keep each other's, however their runs overlap.
    """
    path = Path(directory) / METADATA_FILE
    metadata = json.loads(path.read_text())
    for key in remove:
        metadata.pop(key, None)
    for key in merge:
        if not isinstance(entries.get(key), dict):
            raise ValueError(f"update_metadata: merge names {key!r}, which is not a dict entry")
        entries[key] = {**metadata.get(key, {}), **entries[key]}
    metadata.update(entries)
    write_json_atomic(path, metadata)
    return metadata
