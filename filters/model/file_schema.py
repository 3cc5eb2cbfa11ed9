"""The model file format's names and keys, and the checks that a model's JSON keeps to them.

A model folder holds ``model.safetensors`` (:data:`WEIGHTS_FILE`) and ``model.json``
(:data:`METADATA_FILE`), which records the SHA-256 of the weights (:func:`sha256_of`). The
sections the loader reads are checked here, each error naming the file, the section and the key:
a fixed-schema section refuses keys the format does not know (:func:`check_keys`; e.g. a misspelt
``hidden_widht`` in ``network``, :data:`NETWORK_KEYS`), ``system`` must equal the code's
description key by key (:func:`check_system`), and a ``certification`` or
``closed_loop_certification`` must hold a finite ``level`` (:func:`check_certificates`: the one
field the filter reads; the certificates' other fields are their provenance, written by
:mod:`filters.assurance`, and free).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from filters.model.network import DEFAULT_PARAM_ENCODING
from safe_envs.systems import ControlAffineSystem

WEIGHTS_FILE = "model.safetensors"
METADATA_FILE = "model.json"
FORMAT_VERSION = 1
NETWORK_TYPE = "siren_exact_bc"
#: the keys of the ``network`` section (:func:`~filters.model.file_writing.network_description`
#: writes them all; models from before ``param_encoding`` existed lack it, see
#: :func:`stored_description`)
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
#: a terminal model (time-marching; :func:`~filters.model.file_writing.network_description` writes it only then)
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


#: the section of certificates over named input regions (e.g. the env's starts), keyed by region
REGION_CERTIFICATES = "region_certifications"


def check_certificates(metadata: dict[str, Any], meta_path: Path) -> None:
    """A certificate section must be an object with a finite number ``level``; so must each entry
    of the region certificates."""
    for section in CERTIFICATE_SECTIONS:
        _check_certificate(metadata.get(section), section, meta_path)
    regions = metadata.get(REGION_CERTIFICATES)
    if regions is None:
        return
    if not isinstance(regions, dict):
        raise ValueError(
            f"model metadata {meta_path}: '{REGION_CERTIFICATES}' must be an object keyed by region, got {regions!r}"
        )
    for name, record in regions.items():
        _check_certificate(record, f"{REGION_CERTIFICATES}.{name}", meta_path)


def _check_certificate(record: Any, section: str, meta_path: Path) -> None:
    if record is None:
        return
    if not isinstance(record, dict):
        raise ValueError(f"model metadata {meta_path}: '{section}' must be an object, got {record!r}")
    level = record.get("level")
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not math.isfinite(level):
        raise ValueError(
            f"model metadata {meta_path}: {section}.level must be a finite number (the certified level), "
            f"got {level!r}; the section's keys are {', '.join(record)}"
        )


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
        recorded_constants = system.recorded_constants(recorded_constants)
        recorded = {**recorded, "constants": recorded_constants}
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


def stored_description(entry: dict[str, Any]) -> dict[str, Any]:
    """A stored network description with the defaults of fields older models lack filled in."""
    return {"param_encoding": DEFAULT_PARAM_ENCODING, **entry}
