"""A value function as the bytes of its two files: what a Ray worker loads instead of a pickled
torch module (:mod:`filters.assurance.backend`)."""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

from filters.model.file_format import METADATA_FILE, WEIGHTS_FILE, save_model
from filters.model.query_options import QueryOptions
from filters.model.value_function import ValueFunction, load_value_function
from safe_envs.scenarios import is_scenario

__all__ = ["ModelFiles"]


@dataclass(frozen=True)
class ModelFiles:
    """A value function as the bytes of its two files, the SHA-256 of its weights and its query
    options: what a worker loads (a few hundred kB through the object store).

    The files are written from the driver's model in memory (:func:`filters.model.file_format.save_model`),
    so the worker gets exactly the weights and metadata the driver uses, even for a model that was
    never saved or whose folder changed since it was loaded.
    """

    scenario: str
    metadata: bytes
    weights: bytes
    weights_sha256: str
    options: QueryOptions

    @classmethod
    def of(cls, vf: ValueFunction) -> ModelFiles:
        with tempfile.TemporaryDirectory(prefix="param-reach-model-") as folder:
            save_model(folder, vf.network, dict(vf.metadata))
            metadata = (Path(folder) / METADATA_FILE).read_bytes()
            weights = (Path(folder) / WEIGHTS_FILE).read_bytes()
        return cls(vf.scenario, metadata, weights, hashlib.sha256(weights).hexdigest(), vf.options)

    @property
    def key(self) -> str:
        """Identifies the model and its options (a worker loads each once)."""
        text = f"{self.weights_sha256}:{hashlib.sha256(self.metadata).hexdigest()}:{self.options}"
        return hashlib.sha256(text.encode()).hexdigest()

    def load(self) -> ValueFunction:
        """The value function these files hold, on the CPU, after checking the weights against the
        driver's hash; it has no folder (``directory`` None): a worker writes no model file."""
        received = hashlib.sha256(self.weights).hexdigest()
        if received != self.weights_sha256:
            raise ValueError(
                f"the {self.scenario} model's weights arrived with SHA-256 {received}, not the driver's "
                f"{self.weights_sha256}: corrupted in transit"
            )
        if not is_scenario(self.scenario):
            raise ValueError(
                f"scenario {self.scenario!r} is not registered on this worker: pass the module that registers "
                "it as a plugin (--plugin MODULE, or RayBackend(plugins=[...])) and make it importable there"
            )
        if json.loads(self.metadata).get("weights_sha256") != self.weights_sha256:
            raise ValueError(f"the {self.scenario} model's metadata names other weights than the ones sent")
        with tempfile.TemporaryDirectory(prefix="param-reach-model-") as folder:
            (Path(folder) / METADATA_FILE).write_bytes(self.metadata)
            (Path(folder) / WEIGHTS_FILE).write_bytes(self.weights)
            vf = load_value_function(folder, expected_scenario=self.scenario)
        vf.directory = None
        return vf.with_options(self.options)
