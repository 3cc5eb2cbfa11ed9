"""Loading and querying a trained parameter-conditioned value function (numpy in, numpy out).

A model is a folder with ``model.safetensors`` (the weights, loaded without unpickling) and
``model.json`` (scenario, system description, network shape, training configuration, code
version, validation metrics and, once certified, the certified level).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from filters.network import ValueNetwork
from safe_envs.systems import SYSTEMS, ControlAffineSystem, get_system

MODELS_DIR = Path(__file__).resolve().parent.parent / "trained_models"
WEIGHTS_FILE = "model.safetensors"
METADATA_FILE = "model.json"
FORMAT_VERSION = 1


def _sha256(path: Path) -> str:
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
    metadata = dict(metadata)
    metadata["format_version"] = FORMAT_VERSION
    metadata["weights_sha256"] = _sha256(weights)
    write_json_atomic(directory / METADATA_FILE, metadata)
    return directory


def update_metadata(directory: str | Path, **entries: Any) -> dict[str, Any]:
    """Merge entries (e.g. validation metrics) into a model's JSON."""
    path = Path(directory) / METADATA_FILE
    metadata = json.loads(path.read_text())
    metadata.update(entries)
    write_json_atomic(path, metadata)
    return metadata


def resolve_model_dir(name_or_path: str | Path) -> Path:
    """A scenario name maps to ``trained_models/<name>``; anything else is taken as a folder."""
    if isinstance(name_or_path, str) and name_or_path in SYSTEMS:
        return MODELS_DIR / name_or_path
    path = Path(name_or_path)
    if not path.exists():
        if isinstance(name_or_path, str) and os.sep not in name_or_path and not path.suffix:
            raise ValueError(f"unknown scenario {name_or_path!r}; expected one of {sorted(SYSTEMS)} or a model folder")
        raise FileNotFoundError(f"model folder {path} does not exist")
    return path


class ValueFunction:
    """V(x, τ; β) with its gradient and the optimal inputs it implies, batched over states."""

    def __init__(
        self,
        network: ValueNetwork,
        metadata: dict[str, Any],
        device: str | torch.device = "cpu",
        directory: Path | None = None,
    ):
        self.directory = directory
        self.network = network.to(device).eval()
        for parameter in self.network.parameters():
            parameter.requires_grad_(False)
        self.system: ControlAffineSystem = network.system
        self.metadata = metadata
        self.device = torch.device(device)

    # ----- description ------------------------------------------------------------------
    @property
    def scenario(self) -> str:
        return self.system.name

    @property
    def horizon(self) -> float:
        return float(self.system.horizon)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.system.state_names

    @property
    def param_names(self) -> tuple[str, ...]:
        return self.system.param_names

    @property
    def state_bounds(self) -> np.ndarray:
        """(n, 2) array of [low, high] per state."""
        return np.stack([self.system.state_low, self.system.state_high], axis=1)

    @property
    def param_bounds(self) -> np.ndarray:
        """(p, 2) array of [low, high] per parameter: the range the model was trained on."""
        return np.stack([self.system.param_low, self.system.param_high], axis=1)

    @property
    def problem(self) -> str:
        return self.system.problem

    @property
    def certified_level(self) -> float | None:
        """The level δ with a probabilistic safety guarantee, where the model has been certified."""
        certification = self.metadata.get("certification")
        return None if certification is None else float(certification["level"])

    # ----- input checks -----------------------------------------------------------------
    def _prepare(
        self, states: Any, params: Any, horizon: float | None, clamp_params: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        states = np.asarray(states, dtype=np.float64)
        n, p = self.system.state_dim, self.system.param_dim
        if states.ndim != 2 or states.shape[1] != n:
            raise ValueError(f"states must have shape (N, {n}) ({', '.join(self.state_names)}), got {states.shape}")
        params = np.asarray(params, dtype=np.float64)
        if params.ndim == 1:
            if params.shape[0] != p:
                raise ValueError(
                    f"params must have shape ({p},) or (N, {p}) ({', '.join(self.param_names)}), got {params.shape}"
                )
            params = np.repeat(params[None], states.shape[0], axis=0)
        elif params.ndim != 2 or params.shape[1] != p or params.shape[0] != states.shape[0]:
            raise ValueError(f"params must have shape ({p},) or ({states.shape[0]}, {p}), got {params.shape}")
        if not np.all(np.isfinite(states)):
            raise ValueError("states contain NaN or infinite values")
        if not np.all(np.isfinite(params)):
            raise ValueError("params contain NaN or infinite values")
        low, high = self.system.param_low, self.system.param_high
        outside = (params < low - 1e-9) | (params > high + 1e-9)
        if np.any(outside):
            if not clamp_params:
                column = int(np.argwhere(outside)[0, 1])
                bad = params[outside.any(axis=1)][0, column]
                raise ValueError(
                    f"parameter {self.param_names[column]}={bad:g} is outside the trained range "
                    f"[{low[column]:g}, {high[column]:g}]; pass clamp_params=True to clamp"
                )
            params = np.clip(params, low, high)
        tau = self.horizon if horizon is None else float(horizon)
        if not (0.0 <= tau <= self.horizon + 1e-9) or math.isnan(tau):
            raise ValueError(f"horizon {tau:g} is outside the trained range [0, {self.horizon:g}]")
        to_tensor = lambda array: torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32, device=self.device)  # noqa: E731
        states_t = to_tensor(self.system.wrap_state(states))
        return states_t, torch.full((states.shape[0],), tau, dtype=torch.float32, device=self.device), to_tensor(params)

    # ----- queries ----------------------------------------------------------------------
    def value(self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False) -> np.ndarray:
        """V(x, τ; β), shape (N,)."""
        state, tau, beta = self._prepare(states, params, horizon, clamp_params)
        with torch.inference_mode():
            return self.network(state, tau, beta).double().cpu().numpy()

    def _value_and_gradient_t(self, state: torch.Tensor, tau: torch.Tensor, beta: torch.Tensor):
        with torch.enable_grad():
            state = state.detach().requires_grad_(True)
            value = self.network(state, tau, beta)
            (gradient,) = torch.autograd.grad(value.sum(), state)
        return value.detach(), gradient

    def value_and_gradient(
        self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and ∂V/∂x (N, n) in physical units, from one network pass."""
        state, tau, beta = self._prepare(states, params, horizon, clamp_params)
        value, gradient = self._value_and_gradient_t(state, tau, beta)
        return value.double().cpu().numpy(), gradient.double().cpu().numpy()

    def gradient(
        self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False
    ) -> np.ndarray:
        """∂V/∂x in physical units, shape (N, n)."""
        return self.value_and_gradient(states, params, horizon, clamp_params)[1]

    def optimal_control(
        self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False
    ) -> np.ndarray:
        """The control that is optimal for the problem (escape for avoid, steer in for reach), (N, m)."""
        state, tau, beta = self._prepare(states, params, horizon, clamp_params)
        _, gradient = self._value_and_gradient_t(state, tau, beta)
        return self.system.optimal_control(state, gradient, beta).double().cpu().numpy()

    def optimal_disturbance(
        self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False
    ) -> np.ndarray:
        """The worst-case disturbance, (N, k); a ValueError for systems without disturbance."""
        if not self.system.has_disturbance:
            raise ValueError(f"{self.scenario} has no disturbance")
        state, tau, beta = self._prepare(states, params, horizon, clamp_params)
        _, gradient = self._value_and_gradient_t(state, tau, beta)
        return self.system.optimal_disturbance(state, gradient, beta).double().cpu().numpy()

    def __repr__(self) -> str:
        return f"ValueFunction(scenario={self.scenario!r}, horizon={self.horizon}, params={self.param_names})"


def load_value_function(
    name_or_path: str | Path = "air3d", device: str = "cpu", expected_scenario: str | None = None
) -> ValueFunction:
    """Load a shipped model by scenario name, or a model folder by path.

    Raises FileNotFoundError for a missing folder or file and ValueError for an unknown scenario,
    a corrupt file, or weights that do not match their metadata or the expected scenario.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from filters.training import TrainConfig, build_network

    directory = resolve_model_dir(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in SYSTEMS:
        expected_scenario = expected_scenario or name_or_path
    meta_path, weights_path = directory / METADATA_FILE, directory / WEIGHTS_FILE
    for path in (meta_path, weights_path):
        if not path.is_file():
            raise FileNotFoundError(f"model file {path} is missing")
    try:
        metadata = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"model metadata {meta_path} is corrupt: {error}") from error
    scenario = metadata.get("scenario")
    if scenario not in SYSTEMS:
        raise ValueError(f"model metadata {meta_path} names an unknown scenario {scenario!r}")
    if expected_scenario is not None and scenario != expected_scenario:
        raise ValueError(f"model in {directory} is for scenario {scenario!r}, not {expected_scenario!r}")
    expected_hash = metadata.get("weights_sha256")
    if expected_hash is not None and _sha256(weights_path) != expected_hash:
        raise ValueError(f"weights {weights_path} do not match the hash in {meta_path}: corrupt or replaced file")
    system = get_system(scenario)
    if metadata.get("system") is not None and metadata["system"] != json.loads(json.dumps(system.describe())):
        raise ValueError(
            f"model in {directory} was trained on a different description of {scenario!r} than this code has"
        )
    config = TrainConfig.from_dict(metadata["training_config"])
    network = build_network(system, config)
    try:
        tensors = load_file(str(weights_path))
    except (SafetensorError, OSError, ValueError) as error:
        raise ValueError(f"weights {weights_path} are corrupt or unreadable: {error}") from error
    try:
        network.load_state_dict(tensors)
    except RuntimeError as error:
        raise ValueError(f"weights {weights_path} do not match the network in {meta_path}: {error}") from error
    return ValueFunction(network, metadata, device, directory)
