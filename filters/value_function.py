"""Loading and querying a trained parameter-conditioned value function (numpy in, numpy out).

A model is a folder with ``model.safetensors`` (the weights, loaded without unpickling) and
``model.json`` (scenario, system description, network shape, training configuration, code
version, validation metrics and, once certified, the certified level).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from filters.model_io import (
    METADATA_FILE,
    WEIGHTS_FILE,
    check_system,
    load_network,
    read_metadata,
    save_model,
    update_metadata,
    write_json_atomic,
)
from filters.network import ValueNetwork
from safe_envs.scenarios import get_system, is_scenario, scenario_names
from safe_envs.systems import ControlAffineSystem

MODELS_DIR = Path(__file__).resolve().parent.parent / "trained_models"

__all__ = [
    "METADATA_FILE",
    "MODELS_DIR",
    "WEIGHTS_FILE",
    "ValueFunction",
    "load_value_function",
    "resolve_model_dir",
    "save_model",
    "update_metadata",
    "write_json_atomic",
]


def resolve_model_dir(name_or_path: str | Path) -> Path:
    """A registered scenario name maps to ``trained_models/<name>``; anything else is taken as a folder."""
    if is_scenario(name_or_path):
        return MODELS_DIR / name_or_path
    path = Path(name_or_path)
    if not path.exists():
        if isinstance(name_or_path, str) and os.sep not in name_or_path and not path.suffix:
            raise ValueError(f"unknown scenario {name_or_path!r}; expected one of {scenario_names()} or a model folder")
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

    def value_and_gradient_tensors(
        self, state: torch.Tensor, tau: torch.Tensor, beta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """V and ∂V/∂x for tensors already on the model's device (no input checks: for batched tools)."""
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
        value, gradient = self.value_and_gradient_tensors(state, tau, beta)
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
        _, gradient = self.value_and_gradient_tensors(state, tau, beta)
        return self.system.optimal_control(state, gradient, beta).double().cpu().numpy()

    def optimal_disturbance(
        self, states: Any, params: Any, horizon: float | None = None, clamp_params: bool = False
    ) -> np.ndarray:
        """The worst-case disturbance, (N, k); a ValueError for systems without disturbance."""
        if not self.system.has_disturbance:
            raise ValueError(f"{self.scenario} has no disturbance")
        state, tau, beta = self._prepare(states, params, horizon, clamp_params)
        _, gradient = self.value_and_gradient_tensors(state, tau, beta)
        return self.system.optimal_disturbance(state, gradient, beta).double().cpu().numpy()

    def __repr__(self) -> str:
        return f"ValueFunction(scenario={self.scenario!r}, horizon={self.horizon}, params={self.param_names})"


def load_value_function(
    name_or_path: str | Path = "air3d", device: str = "cpu", expected_scenario: str | None = None
) -> ValueFunction:
    """Load a shipped model by scenario name, or a model folder by path.

    Raises FileNotFoundError for a missing folder or file and ValueError for an unknown scenario,
    a corrupt file, weights that do not match their metadata or the expected scenario, and a
    model trained with other constants than the code's system description (naming the constant).
    """
    directory = resolve_model_dir(name_or_path)
    if is_scenario(name_or_path):
        expected_scenario = expected_scenario or name_or_path
    metadata = read_metadata(directory)
    scenario = metadata.get("scenario")
    if not is_scenario(scenario):
        raise ValueError(
            f"model metadata {directory / METADATA_FILE} names an unknown scenario {scenario!r}; "
            f"registered: {scenario_names()}"
        )
    if expected_scenario is not None and scenario != expected_scenario:
        raise ValueError(f"model in {directory} is for scenario {scenario!r}, not {expected_scenario!r}")
    system = get_system(scenario)
    check_system(metadata, system, directory)
    network = load_network(directory, metadata, system)
    return ValueFunction(network, metadata, device, directory)
