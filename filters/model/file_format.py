"""The model file format: a folder with ``model.safetensors`` and ``model.json``.

The weights are safetensors (loaded without unpickling); the JSON names the scenario, the
system description it was trained on (constants included), the network's shape, the training
configuration, the code version, validation figures and, once certified, the certificate, and
the SHA-256 of the weights. The format depends on the network only, not on the trainer.

This module is its one import path; the work lies in four modules of one job each:

- :mod:`filters.model.file_schema`: the file names and the keys of the sections, and the checks
  that a JSON keeps to them (unknown keys refused, ``system`` equal to the code's description,
  certificates with a finite ``level``);
- :mod:`filters.model.file_writing`: atomic writes of a model folder and merges into its JSON;
- :mod:`filters.model.file_reading`: reading the JSON and loading the network it describes,
  with the terminal model a time-marched model continues (:class:`TerminalModelMismatch` where
  that is of another hash, scenario or dynamics);
- :mod:`filters.model.validation_records`: the two measured records of ``validation`` that the
  filter reads for its warnings, :func:`grid_error` and :class:`TubeGrowth`.
"""

from __future__ import annotations

from filters.model.file_reading import load_network, load_terminal, read_metadata, terminal_system
from filters.model.file_schema import (
    CERTIFICATE_SECTIONS,
    FORMAT_VERSION,
    MARCHED_FORMULA,
    METADATA_FILE,
    NETWORK_KEYS,
    NETWORK_TYPE,
    OPTIONAL_NETWORK_KEYS,
    PLAIN_FORMULA,
    TERMINAL_KEYS,
    WEIGHTS_FILE,
    TerminalModelMismatch,
    check_certificates,
    check_keys,
    check_system,
    sha256_of,
    stored_description,
)
from filters.model.file_writing import (
    network_description,
    save_model,
    terminal_record,
    update_metadata,
    write_json_atomic,
)
from filters.model.validation_records import TubeGrowth, grid_error

__all__ = [
    "CERTIFICATE_SECTIONS",
    "FORMAT_VERSION",
    "MARCHED_FORMULA",
    "METADATA_FILE",
    "NETWORK_KEYS",
    "NETWORK_TYPE",
    "OPTIONAL_NETWORK_KEYS",
    "PLAIN_FORMULA",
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
