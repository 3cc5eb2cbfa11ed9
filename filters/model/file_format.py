"""The model file format: a folder with ``model.safetensors`` and ``model.json``.

The weights are safetensors (loaded without unpickling); the JSON names the scenario, the
system description it was trained on (constants included), the network's shape, the training
configuration, the code version, validation figures and, once certified, the certificate, and
the SHA-256 of the weights. Writes are atomic (a temporary file and a rename), so a reader
never sees half a file. This module depends on the network only, not on the trainer.

The sections the loader reads are checked as it reads them, each error naming the file, the
section and the key: ``network`` has a fixed set of keys (:data:`NETWORK_KEYS`; an unknown one,
e.g. a misspelt ``hidden_widht``, is refused rather than ignored), ``system`` must equal the
code's description key by key, and a ``certification`` or ``closed_loop_certification`` must
hold a finite ``level`` (the one field the filter reads; the certificates' other fields are
their provenance, written by :mod:`filters.assurance`, and free). It also reads two measured
records of ``validation`` for the filter's warnings: :func:`grid_error` and :class:`TubeGrowth`.

A model that continues a terminal model past its horizon (time-marching, see ValueNetwork)
records it in ``network.terminal_model`` (:data:`TERMINAL_KEYS`): its folder relative to the
model's, its weights' SHA-256 and its horizon. Loading resolves and loads it, and refuses
(:class:`TerminalModelMismatch`) weights of another hash, another scenario or other dynamics.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from filters.model.network import DEFAULT_PARAM_ENCODING, ValueNetwork, check_param_encoding
from safe_envs.systems import ControlAffineSystem

WEIGHTS_FILE = "model.safetensors"
METADATA_FILE = "model.json"
FORMAT_VERSION = 1
NETWORK_TYPE = "siren_exact_bc"
#: the keys of the ``network`` section (:func:`network_description` writes them all; models from
#: before ``param_encoding`` existed lack it, see :func:`stored_description`)
NETWORK_KEYS = (
    "type",
    "input_dim",
    "hidden_width",
    "hidden_layers",
    "omega0",
    "value_scale",
    "param_encoding",
    "formula",
)
#: the keys a ``network`` section may hold besides: ``terminal_model`` where the network continues
#: a terminal model (time-marching; :func:`network_description` writes it only then)
OPTIONAL_NETWORK_KEYS = ("terminal_model",)
#: the keys of ``network.terminal_model``: the terminal model's folder relative to this model's,
#: the SHA-256 of its weights and its horizon T1 (time-marching, see ValueNetwork)
TERMINAL_KEYS = ("path", "weights_sha256", "horizon")
PLAIN_FORMULA = "V = l(x; beta) + (tau / T) * value_scale * NN(x, tau, beta)"
MARCHED_FORMULA = (
    "V = V_terminal(x, min(tau, T1); beta) + (max(tau - T1, 0) / (T - T1)) * value_scale * NN(x, tau - T1, beta)"
)


class TerminalModelMismatch(ValueError):
    """A model's terminal model is missing, of another system, or not the one it was trained on
    (its weights' SHA-256 differs from the one the model records)."""


#: the sections that hold a certified level, which the filter takes as its threshold
CERTIFICATE_SECTIONS = ("certification", "closed_loop_certification")


def sha256_of(path: Path) -> str:
    """The SHA-256 of a file, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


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
    """``network.terminal_model`` for a network built by :func:`load_terminal` (which notes the
    terminal's folder and hash on it): the folder relative to ``directory``, the hash and T1."""
    source = getattr(network.terminal, "source", None)
    if source is None:
        raise ValueError("the network's terminal model was not loaded from a model folder (load_terminal): no record")
    folder, sha256 = source
    path = Path(os.path.relpath(folder, Path(directory).resolve())) if directory is not None else folder
    return {"path": path.as_posix(), "weights_sha256": sha256, "horizon": network.terminal_horizon}


def terminal_system(system: ControlAffineSystem, metadata: dict[str, Any], directory: Path) -> ControlAffineSystem:
    """The system a terminal model in ``directory`` was trained on: ``system`` with the constants
    that set its horizon as that model records them (three_vehicle's ``tube_horizon``).

    Refuses (:class:`TerminalModelMismatch`) a model of another scenario, or one whose other
    constants or description differ: its V would solve another game.
    """
    meta_path = directory / METADATA_FILE
    if metadata.get("scenario") != system.name:
        raise TerminalModelMismatch(
            f"terminal model {directory} is of {metadata.get('scenario')!r}, the model of {system.name!r}"
        )
    recorded = (metadata.get("system") or {}).get("constants", {})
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


def load_terminal(
    directory: str | Path, system: ControlAffineSystem, expected_sha256: str | None = None
) -> ValueNetwork:
    """The terminal model in ``directory`` for a network of ``system`` (hash-checked, with its own
    terminal where it has one), its folder and hash noted on it as ``source``.

    Refuses (:class:`TerminalModelMismatch`, naming both hashes) weights other than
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


def check_keys(entry: dict[str, Any], allowed: Iterable[str], section: str, meta_path: Path) -> None:
    """Refuse keys of a fixed-schema section that the format does not know, naming them, the
    section, the file and the keys it allows (an unknown key is a typo or a newer format, and
    either way means the file does not say what the loader would take it to say)."""
    allowed = tuple(allowed)
    unknown = [key for key in entry if key not in allowed]
    if unknown:
        plural = "s" if len(unknown) > 1 else ""
        raise ValueError(
            f"model metadata {meta_path}: unknown key{plural} {', '.join(map(repr, unknown))} in the "
            f"'{section}' section; the allowed keys are {', '.join(allowed)}"
        )


def check_certificates(metadata: dict[str, Any], meta_path: Path) -> None:
    """A certificate section must be an object with a finite number ``level``."""
    for section in CERTIFICATE_SECTIONS:
        record = metadata.get(section)
        if record is None:
            continue
        if not isinstance(record, dict):
            raise ValueError(f"model metadata {meta_path}: '{section}' must be an object, got {record!r}")
        level = record.get("level")
        if isinstance(level, bool) or not isinstance(level, (int, float)) or not math.isfinite(level):
            raise ValueError(
                f"model metadata {meta_path}: {section}.level must be a finite number (the certified level), "
                f"got {level!r}; the section's keys are {', '.join(record)}"
            )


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


def check_system(metadata: dict[str, Any], system: ControlAffineSystem, directory: Path) -> None:
    """Refuse a model trained on another description of the system, naming what differs."""
    recorded = metadata.get("system")
    if recorded is None:
        return
    if not isinstance(recorded, dict):
        raise ValueError(f"model metadata {directory / METADATA_FILE}: 'system' must be an object")
    current = json.loads(json.dumps(system.describe()))
    meta_path = directory / METADATA_FILE
    check_keys(recorded, current, "system", meta_path)
    recorded_constants, current_constants = recorded.get("constants", {}), current["constants"]
    if isinstance(recorded_constants, dict):
        check_keys(recorded_constants, current_constants, "system.constants", meta_path)
    for name in sorted(set(recorded_constants) | set(current_constants)):
        if recorded_constants.get(name) != current_constants.get(name):
            raise ValueError(
                f"model in {directory} was trained with {system.name} constant {name}="
                f"{recorded_constants.get(name)!r}, the code has {current_constants.get(name)!r}"
            )
    for key in sorted(set(recorded) | set(current)):
        if recorded.get(key) != current.get(key):
            raise ValueError(
                f"model in {directory} was trained on a different description of {system.name!r}: "
                f"{key} is {recorded.get(key)!r} there and {current.get(key)!r} in the code"
            )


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


def stored_description(entry: dict[str, Any]) -> dict[str, Any]:
    """A stored network description with the defaults of fields older models lack filled in."""
    return {"param_encoding": DEFAULT_PARAM_ENCODING, **entry}


def _param_encoding(entry: dict[str, Any], meta_path: Path, system: ControlAffineSystem) -> str:
    """The network's β encoding (see :func:`stored_description` for models from before it existed)."""
    encoding = stored_description(entry)["param_encoding"]
    try:
        check_param_encoding(system, encoding)
    except ValueError as error:
        raise ValueError(f"model metadata {meta_path}: network {error}") from error
    return encoding


def grid_error(metadata: dict[str, Any]) -> float | None:
    """The model's measured error in V's units, where one is recorded: the largest RMS difference
    between its V and a grid solver's over the compared box, among the rows of ``validation.grid``
    (the grid-agreement benchmarks write them); None where no row records one."""
    grid = (metadata.get("validation") or {}).get("grid") or {}
    errors = [row.get("mse") for row in grid.get("rows", ()) if isinstance(row, dict)]
    errors = [float(e) for e in errors if isinstance(e, (int, float)) and math.isfinite(e) and e >= 0]
    return math.sqrt(max(errors)) if errors else None


@dataclasses.dataclass(frozen=True)
class TubeGrowth:
    """How much the tube {V ≤ 0} still changes in the last ``delta_s`` of the model's horizon, on
    ``samples`` uniform samples of the state box and β (benchmarks/tube_convergence.py, stored as
    ``validation.tube_convergence``).

    ``joined``: the share of the box inside the tube at T but not at T − ΔT; ``left``: inside at
    T − ΔT but not at T. The true tube only grows with τ, so ``left`` is the learned V's noise at
    the tube's edge, and the tube still grows where ``joined`` exceeds it by more than three
    standard errors of the difference (≈ sqrt((joined + left) / samples)).
    """

    delta_s: float
    samples: int
    joined: float
    left: float

    RECORD = "tube_convergence"

    @property
    def net_per_s(self) -> float:
        """The net share of the box that joins the tube per second at T."""
        return (self.joined - self.left) / self.delta_s

    @property
    def stderr_per_s(self) -> float:
        """The standard error of :attr:`net_per_s` from the sampling."""
        return math.sqrt((self.joined + self.left) / self.samples) / self.delta_s

    @property
    def still_grows(self) -> bool:
        """Whether the tube measurably grows at T (net growth beyond three standard errors)."""
        return self.net_per_s > 3.0 * self.stderr_per_s

    def record(self, how: str) -> dict[str, Any]:
        """The ``validation.tube_convergence`` entry, with ``how`` it was measured."""
        return {
            "delta_s": self.delta_s,
            "samples": self.samples,
            "joined_fraction": self.joined,
            "left_fraction": self.left,
            "net_growth_per_s": self.net_per_s,
            "growth_stderr_per_s": self.stderr_per_s,
            "how": how,
        }

    @classmethod
    def recorded(cls, metadata: dict[str, Any]) -> TubeGrowth | None:
        """The measurement the model's JSON records, or None where it records none (or a malformed one)."""
        record = (metadata.get("validation") or {}).get(cls.RECORD)
        if not isinstance(record, dict):
            return None
        try:
            growth = cls(
                float(record["delta_s"]),
                int(record["samples"]),
                float(record["joined_fraction"]),
                float(record["left_fraction"]),
            )
        except (KeyError, TypeError, ValueError):
            return None
        values = (growth.delta_s, growth.joined, growth.left)
        if not (all(map(math.isfinite, values)) and growth.delta_s > 0 and growth.samples > 0):
            return None
        return growth


__all__ = [
    "CERTIFICATE_SECTIONS",
    "FORMAT_VERSION",
    "METADATA_FILE",
    "NETWORK_KEYS",
    "NETWORK_TYPE",
    "OPTIONAL_NETWORK_KEYS",
    "TERMINAL_KEYS",
    "WEIGHTS_FILE",
    "TerminalModelMismatch",
    "TubeGrowth",
    "check_certificates",
    "check_keys",
    "check_system",
    "grid_error",
    "load_network",
    "load_terminal",
    "network_description",
    "read_metadata",
    "save_model",
    "sha256_of",
    "stored_description",
    "terminal_record",
    "terminal_system",
    "update_metadata",
    "write_json_atomic",
]
