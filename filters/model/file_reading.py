"""Reading a model folder: its JSON, checked as it is read, and the network it describes.

:func:`read_metadata` reads the JSON and checks its certificates; :func:`load_network` checks
the weights against the recorded hash and the ``network`` section against
:data:`~filters.model.file_schema.NETWORK_KEYS` and the types of its fields, then builds the
network and loads its weights (safetensors, without unpickling). A model that continues a terminal
model names it in ``network.terminal_model``: loading resolves it relative to the model's folder
and loads it (:func:`load_terminal`), and refuses (:class:`~filters.model.file_schema.TerminalModelMismatch`) weights of
another hash, another scenario or other dynamics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import Any

from filters.model.file_schema import (
    METADATA_FILE,
    NETWORK_KEYS,
    NETWORK_TYPE,
    OPTIONAL_NETWORK_KEYS,
    TERMINAL_KEYS,
    WEIGHTS_FILE,
    TerminalModelMismatch,
    check_certificates,
    check_keys,
    check_system,
    sha256_of,
    stored_description,
)
from filters.model.network import ValueNetwork, check_param_encoding
from safe_envs.systems import ControlAffineSystem


def read_metadata(directory: Path) -> dict[str, Any]:
    """The model's JSON as a dict, or an error that names the file and what is wrong."""
    meta_path, weights_path = directory / METADATA_FILE, directory / WEIGHTS_FILE
    for path in (meta_path, weights_path):
        if not path.is_file():
            raise FileNotFoundError(f"model file {path} is missing")
    try:
        metadata = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"model metadata {meta_path} is corrupt: {error}") from error
    if not isinstance(metadata, dict):
        raise ValueError(f"model metadata {meta_path} must hold a JSON object, got {type(metadata).__name__}")
    check_certificates(metadata, meta_path)
    return metadata


def load_network(directory: Path, metadata: dict[str, Any], system: ControlAffineSystem) -> ValueNetwork:
    """The network the JSON describes, with its weights (checked against the recorded hash)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    meta_path, weights_path = directory / METADATA_FILE, directory / WEIGHTS_FILE
    expected_hash = metadata.get("weights_sha256")
    if expected_hash is None:
        warnings.warn(
            f"model metadata {meta_path} records no weights_sha256: the weights cannot be checked for corruption",
            stacklevel=3,
        )
    elif sha256_of(weights_path) != expected_hash:
        raise ValueError(f"weights {weights_path} do not match the hash in {meta_path}: corrupt or replaced file")
    entry = metadata.get("network")
    if not isinstance(entry, dict):
        raise ValueError(f"model metadata {meta_path} has no 'network' object describing the network's shape")
    check_keys(entry, NETWORK_KEYS + OPTIONAL_NETWORK_KEYS, "network", meta_path)
    if entry.get("type", NETWORK_TYPE) != NETWORK_TYPE:
        raise ValueError(f"model metadata {meta_path}: network.type must be {NETWORK_TYPE!r}, got {entry['type']!r}")
    network = ValueNetwork(
        system,
        hidden_width=_field(entry, "hidden_width", int, meta_path),
        hidden_layers=_field(entry, "hidden_layers", int, meta_path),
        omega0=float(_field(entry, "omega0", float, meta_path)),
        value_scale=float(_field(entry, "value_scale", float, meta_path)),
        param_encoding=_param_encoding(entry, meta_path, system),
        terminal=_terminal(entry, directory, system),
    )
    if "input_dim" in entry and entry["input_dim"] != network.input_dim:
        raise ValueError(
            f"model metadata {meta_path}: network.input_dim is {entry['input_dim']!r}, the network the code "
            f"builds for {system.name} takes {network.input_dim} inputs"
        )
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as error:
        raise ValueError(f"weights {weights_path} are corrupt or unreadable: {error}") from error
    try:
        network.load_state_dict(tensors)
    except RuntimeError as error:
        raise ValueError(f"weights {weights_path} do not match the network in {meta_path}: {error}") from error
    return network


def _field(entry: dict[str, Any], name: str, kind: type, where: Path, positive: bool = True) -> Any:
    value = entry.get(name)
    if kind is int:
        good = isinstance(value, int) and not isinstance(value, bool) and (value >= 1 or not positive)
    else:
        good = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        good = good and (value > 0 or not positive)
    if not good:
        expected = "a positive integer" if kind is int else "a positive finite number"
        raise ValueError(f"model metadata {where}: network.{name} must be {expected}, got {value!r}")
    return value


def _param_encoding(entry: dict[str, Any], meta_path: Path, system: ControlAffineSystem) -> str:
    """The network's β encoding (see :func:`~filters.model.file_schema.stored_description` for models
    from before it existed)."""
    encoding = stored_description(entry)["param_encoding"]
    try:
        check_param_encoding(system, encoding)
    except ValueError as error:
        raise ValueError(f"model metadata {meta_path}: network {error}") from error
    return encoding


def _terminal(entry: dict[str, Any], directory: Path, system: ControlAffineSystem) -> ValueNetwork | None:
    """The terminal model ``network.terminal_model`` names (None where it names none), resolved
    relative to the model's folder and checked against the recorded hash and horizon."""
    record = entry.get("terminal_model")
    if record is None:
        return None
    meta_path = directory / METADATA_FILE
    if not isinstance(record, dict):
        raise ValueError(f"model metadata {meta_path}: network.terminal_model must be an object, got {record!r}")
    check_keys(record, TERMINAL_KEYS, "network.terminal_model", meta_path)
    path, sha256 = record.get("path"), record.get("weights_sha256")
    if not isinstance(path, str) or not path or not isinstance(sha256, str) or len(sha256) != 64:
        raise ValueError(
            f"model metadata {meta_path}: network.terminal_model needs a 'path' (a folder) and a 'weights_sha256' "
            f"(64 hex digits), got {record!r}"
        )
    folder = Path(path) if Path(path).is_absolute() else directory / path
    terminal = load_terminal(folder, system, sha256)
    horizon = record.get("horizon")
    if horizon is not None and horizon != terminal.system.horizon:
        raise TerminalModelMismatch(
            f"model metadata {meta_path}: network.terminal_model.horizon is {horizon!r}, the terminal model "
            f"{folder} covers {terminal.system.horizon}"
        )
    if not 0 < terminal.system.horizon < system.horizon:
        raise TerminalModelMismatch(
            f"model metadata {meta_path}: the terminal model's horizon {terminal.system.horizon} s must lie "
            f"strictly between 0 and the model's {system.horizon} s"
        )
    return terminal


def load_terminal(
    directory: str | Path, system: ControlAffineSystem, expected_sha256: str | None = None
) -> ValueNetwork:
    """The terminal model in ``directory`` for a network of ``system`` (hash-checked, with its own
    terminal where it has one), its folder and hash noted on it as ``source``.

    Refuses (:class:`~filters.model.file_schema.TerminalModelMismatch`, naming both hashes) weights other than
    ``expected_sha256``, the hash the marched model records.
    """
    directory = Path(directory).resolve()
    try:
        metadata = read_metadata(directory)
    except (FileNotFoundError, ValueError) as error:
        raise TerminalModelMismatch(f"terminal model {directory} cannot be read: {error}") from error
    actual = sha256_of(directory / WEIGHTS_FILE)
    if expected_sha256 is not None and actual != expected_sha256:
        raise TerminalModelMismatch(
            f"terminal model {directory} has weights of SHA-256 {actual}, the model was trained on {expected_sha256}: "
            "it was retrained or replaced since, and the model continues another V; retrain it or restore that file"
        )
    network = load_network(directory, metadata, terminal_system(system, metadata, directory))
    network.source = (directory, actual)
    return network


def terminal_system(system: ControlAffineSystem, metadata: dict[str, Any], directory: Path) -> ControlAffineSystem:
    """The system a terminal model in ``directory`` was trained on: ``system`` with the constants
    that set its horizon as that model records them (three_vehicle's ``tube_horizon``).

    Refuses (:class:`~filters.model.file_schema.TerminalModelMismatch`) a model of another scenario, or one whose other
    constants or description differ: its V would solve another game.
    """
    meta_path = directory / METADATA_FILE
    if metadata.get("scenario") != system.name:
        raise TerminalModelMismatch(
            f"terminal model {directory} is of {metadata.get('scenario')!r}, the model of {system.name!r}"
        )
    recorded = system.recorded_constants((metadata.get("system") or {}).get("constants", {}))
    current = json.loads(json.dumps(system.constants()))
    changes = {name: value for name, value in recorded.items() if name in current and current[name] != value}
    for name, value in changes.items():
        if dataclasses.replace(system, **{name: value}).horizon == system.horizon:
            raise TerminalModelMismatch(
                f"terminal model {meta_path} was trained with {system.name} constant {name}={value!r}, the model "
                f"with {current[name]!r}: only the constants that set the horizon may differ"
            )
    built = dataclasses.replace(system, **changes) if changes else system
    try:
        check_system(metadata, built, directory)
    except ValueError as error:
        raise TerminalModelMismatch(f"terminal model: {error}") from error
    return built
