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

from filters.model.file_format import (
    METADATA_FILE,
    WEIGHTS_FILE,
    check_system,
    load_network,
    read_metadata,
    save_model,
    update_metadata,
    write_json_atomic,
)
from filters.model.network import ValueNetwork
from filters.model.numpy_network import NumpyValueNetwork
from safe_envs.scenarios import get_system, is_scenario, scenario_names
from safe_envs.systems import ControlAffineSystem

MODELS_DIR = Path(__file__).resolve().parents[2] / "trained_models"
#: on an accelerator, batches are evaluated through torch in chunks of this size, so memory stays
#: bounded whatever N is (on the CPU every query takes the numpy copy, see ValueFunction)
CHUNK = 16_384
#: torch's value+gradient keeps every layer's cosines for the backward pass, so its chunks are smaller
GRADIENT_CHUNK = 2_048
FLOAT32_LIMIT = 3.0e38
#: what a query does with states beyond the trained box: refuse (default), clamp them to it, or
#: use the network beyond it (the closed-loop tools do, and flag it)
OUTSIDE_STATES = ("raise", "clamp", "extrapolate")


def _float_array(name: str, values: Any) -> np.ndarray:
    """``values`` as a float64 array, or an error that names the argument."""
    if isinstance(values, (str, bytes)):
        raise TypeError(f"{name} must be numeric, got a string")
    try:
        array = np.asarray(values)
    except ValueError:
        raise ValueError(f"{name} must be a rectangular array (a ragged list was given)") from None
    if np.iscomplexobj(array):
        raise TypeError(f"{name} must be real, got complex values")
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
        raise TypeError(f"{name} must be numeric, got an array of {array.dtype}")
    return array.astype(np.float64, copy=False)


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
        try:
            self.device = torch.device(device)
        except (RuntimeError, TypeError):
            raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda', got {device!r}") from None
        self.directory = directory
        self.network = network.to(self.device).eval()
        for parameter in self.network.parameters():
            parameter.requires_grad_(False)
        self.system: ControlAffineSystem = network.system
        self.metadata = metadata
        # the torch-free copy every CPU query goes through, built now: building it later in a forked
        # worker would touch torch's thread pool there. Small batches run in the calling thread,
        # large ones in chunks over threads (filters.model.numpy_network): faster than torch's intra-op
        # pool at every size, idle and with a core busy (benchmarks/filter_cost.py), and a process
        # forked after torch has run (gymnasium's async vector envs) cannot deadlock in it
        self.numpy_network = self._numpy_copy()
        self._param_low = self.system.param_low - 1e-9  # the range check's tolerance, computed once
        self._param_high = self.system.param_high + 1e-9
        linear = np.array([i not in self.system.periodic_dims for i in range(self.system.state_dim)])
        self._state_low = np.where(linear, self.system.state_low - 1e-9, -np.inf)
        self._state_high = np.where(linear, self.system.state_high + 1e-9, np.inf)
        self._param_low_list, self._param_high_list = self._param_low.tolist(), self._param_high.tolist()
        self._state_low_list, self._state_high_list = self._state_low.tolist(), self._state_high.tolist()

    def _numpy_copy(self) -> NumpyValueNetwork | None:
        """float32, the network's own precision (it agrees with torch to ~1e-6 on V)."""
        if self.device.type != "cpu":
            return None
        return NumpyValueNetwork.from_network(self.network, dtype=np.float32)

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
        self, states: Any, params: Any, horizon: float | None, clamp_params: bool, outside_states: str = "raise"
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """Checked float64 (wrapped states (N, n), τ, params (N, p)); cheap for one state, it runs every step."""
        if not (type(states) is np.ndarray and states.dtype == np.float64):
            states = _float_array("states", states)
        if not (type(params) is np.ndarray and params.dtype == np.float64):
            params = _float_array("params", params)
        n, p = self.system.state_dim, self.system.param_dim
        if states.ndim != 2 or states.shape[1] != n:
            raise ValueError(f"states must have shape (N, {n}) ({', '.join(self.state_names)}), got {states.shape}")
        if params.ndim == 1:
            if params.shape[0] != p:
                raise ValueError(
                    f"params must have shape ({p},) or (N, {p}) ({', '.join(self.param_names)}), got {params.shape}"
                )
            params = np.broadcast_to(params, (states.shape[0], p))
        elif params.ndim != 2 or params.shape[1] != p or params.shape[0] != states.shape[0]:
            raise ValueError(f"params must have shape ({p},) or ({states.shape[0]}, {p}), got {params.shape}")
        # one state (the per-step path) is checked on Python floats first; anything it does not pass
        # (NaN, β out of range, ...) goes through the general checks, which raise or clamp
        if not (states.shape[0] == 1 and self._one_state_is_plain(states, params)):
            params = self._checked_values(states, params, clamp_params)
        if outside_states not in OUTSIDE_STATES:
            raise ValueError(f"outside_states must be one of {OUTSIDE_STATES}, got {outside_states!r}")
        states = self.system.wrap_state(states)
        if outside_states != "extrapolate":
            states = self._check_domain(states, outside_states)
        return states, self._check_horizon(horizon), params

    def _checked_values(self, states: np.ndarray, params: np.ndarray, clamp_params: bool) -> np.ndarray:
        """The general value checks (finite, in float32's range, β in the trained range): raise, or
        return β clamped where ``clamp_params``."""
        if states.size and not np.abs(states).max() <= FLOAT32_LIMIT:  # False for NaN too
            if not np.isfinite(states).all():
                raise ValueError("states contain NaN or infinite values")
            raise ValueError("states beyond float32's range (the network computes in float32)")
        low, high = self._param_low, self._param_high
        inside = (params >= low) & (params <= high)  # False for NaN too: one pass in the common case
        if not inside.all():
            if not np.isfinite(params).all():
                raise ValueError("params contain NaN or infinite values")
            outside = ~inside
            if not clamp_params:
                column = int(np.argwhere(outside)[0, 1])
                bad = params[outside.any(axis=1)][0, column]
                raise ValueError(
                    f"parameter {self.param_names[column]}={bad:g} is outside the trained range "
                    f"[{self.system.param_low[column]:g}, {self.system.param_high[column]:g}]; "
                    "pass clamp_params=True to clamp"
                )
            params = np.clip(params, self.system.param_low, self.system.param_high)
        return params

    def _one_state_is_plain(self, states: np.ndarray, params: np.ndarray) -> bool:
        """Whether one state (1, n) and its β (1, p) need nothing from the general checks: finite,
        within float32's range, β inside the trained range (False sends them through the
        general checks, which raise or clamp)."""
        limit = FLOAT32_LIMIT
        if not all(-limit <= v <= limit for v in states[0].tolist()):  # False for NaN too
            return False
        return all(
            low <= b <= high
            for b, low, high in zip(params[0].tolist(), self._param_low_list, self._param_high_list, strict=True)
        )

    def in_domain(self, states: Any) -> np.ndarray:
        """Whether each state (N, n) lies in the trained box (periodic coordinates always do)."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape[:-1] == (1,):  # the per-step path, on Python floats
            outside = any(
                v < low or v > high
                for v, low, high in zip(states[0].tolist(), self._state_low_list, self._state_high_list, strict=True)
            )
            return np.array([not outside])
        return ~np.any((states < self._state_low) | (states > self._state_high), axis=-1)

    def _check_domain(self, states: np.ndarray, outside_states: str) -> np.ndarray:
        """States beyond the trained box (non-periodic coordinates) raise, or are clamped to it."""
        low, high = self._state_low, self._state_high
        outside = (states < low) | (states > high)
        if not outside.any():
            return states
        if outside_states == "clamp":
            return np.clip(states, self.system.state_low, self.system.state_high)
        row, column = (int(i) for i in np.argwhere(outside)[0])
        raise ValueError(
            f"state {self.state_names[column]}={states[row, column]:g} is outside the trained box "
            f"[{self.system.state_low[column]:g}, {self.system.state_high[column]:g}]; pass outside_states='clamp' "
            "to clamp it to the box, or 'extrapolate' to use the network beyond it"
        )

    def _check_horizon(self, horizon: Any) -> float:
        if horizon is None:
            return self.horizon
        if isinstance(horizon, (bool, str, bytes)) or np.ndim(horizon) != 0:
            raise TypeError(f"horizon must be a number (the time-to-go in s), got {horizon!r}")
        tau = float(horizon)
        if not (0.0 <= tau <= self.horizon + 1e-9) or math.isnan(tau):
            raise ValueError(f"horizon {tau:g} is outside the trained range [0, {self.horizon:g}]")
        return tau

    def _tensors(self, states: np.ndarray, tau: float, params: np.ndarray):
        to_tensor = lambda array: torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32, device=self.device)  # noqa: E731
        return (
            to_tensor(states),
            torch.full((states.shape[0],), tau, dtype=torch.float32, device=self.device),
            to_tensor(params),
        )

    def _numpy_path(self) -> bool:
        """Whether queries go through the numpy copy (on the CPU) rather than torch (an accelerator)."""
        return self.numpy_network is not None

    def _chunks(self, count: int):
        return range(0, count, CHUNK)

    # ----- queries ----------------------------------------------------------------------
    def value(
        self,
        states: Any,
        params: Any,
        horizon: float | None = None,
        clamp_params: bool = False,
        outside_states: str = "raise",
    ) -> np.ndarray:
        """V(x, τ; β), shape (N,)."""
        states, tau, params = self._prepare(states, params, horizon, clamp_params, outside_states)
        return self._trusted_value(states, tau, params)

    def _trusted_value(self, states: np.ndarray, tau: float, params: np.ndarray) -> np.ndarray:
        """V for float64 arrays already checked and wrapped (states (N, n), params (N, p)), e.g.
        successors the filter computed from checked states: the per-call checks are skipped."""
        if self._numpy_path():
            return self.numpy_network.value(states, tau, params)
        out = np.empty(len(states))
        with torch.inference_mode():
            for start in self._chunks(len(states)):
                part = self._tensors(states[start : start + CHUNK], tau, params[start : start + CHUNK])
                out[start : start + CHUNK] = self.network(*part).double().cpu().numpy()
        return out

    def value_and_gradient_tensors(
        self, state: torch.Tensor, tau: torch.Tensor, beta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """V and ∂V/∂x for tensors already on the model's device (no input checks: for batched tools)."""
        return self.network.value_and_state_gradient(state, tau, beta, GRADIENT_CHUNK)

    def value_and_gradient(
        self,
        states: Any,
        params: Any,
        horizon: float | None = None,
        clamp_params: bool = False,
        outside_states: str = "raise",
    ) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and ∂V/∂x (N, n) in physical units, from one network pass (in chunks for large N)."""
        states, tau, params = self._prepare(states, params, horizon, clamp_params, outside_states)
        return self._value_and_gradient(states, tau, params)

    def _value_and_gradient(self, states: np.ndarray, tau: float, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._numpy_path():
            return self.numpy_network.value_and_gradient(states, tau, params)
        value, gradient = self.network.value_and_state_gradient(*self._tensors(states, tau, params), GRADIENT_CHUNK)
        return value.double().cpu().numpy(), gradient.double().cpu().numpy()

    def gradient(
        self,
        states: Any,
        params: Any,
        horizon: float | None = None,
        clamp_params: bool = False,
        outside_states: str = "raise",
    ) -> np.ndarray:
        """∂V/∂x in physical units, shape (N, n)."""
        return self.value_and_gradient(states, params, horizon, clamp_params, outside_states)[1]

    def optimal_control(
        self,
        states: Any,
        params: Any,
        horizon: float | None = None,
        clamp_params: bool = False,
        outside_states: str = "raise",
    ) -> np.ndarray:
        """The control that is optimal for the problem (escape for avoid, steer in for reach), (N, m)."""
        states, tau, params = self._prepare(states, params, horizon, clamp_params, outside_states)
        _, gradient = self._value_and_gradient(states, tau, params)
        return np.asarray(self.system.optimal_control(states, gradient, params), dtype=np.float64)

    def optimal_disturbance(
        self,
        states: Any,
        params: Any,
        horizon: float | None = None,
        clamp_params: bool = False,
        outside_states: str = "raise",
    ) -> np.ndarray:
        """The worst-case disturbance, (N, k); a ValueError for systems without disturbance."""
        if not self.system.has_disturbance:
            raise ValueError(f"{self.scenario} has no disturbance")
        states, tau, params = self._prepare(states, params, horizon, clamp_params, outside_states)
        _, gradient = self._value_and_gradient(states, tau, params)
        return np.asarray(self.system.optimal_disturbance(states, gradient, params), dtype=np.float64)

    def __getstate__(self) -> dict[str, Any]:
        """Pickles without the numpy copy (rebuilt on unpickling), for spawn-based workers."""
        state = dict(self.__dict__)
        state["numpy_network"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.numpy_network = self._numpy_copy()

    def __deepcopy__(self, memo: dict) -> ValueFunction:
        """A value function is immutable (frozen weights): copies share it (Gymnasium's
        ``RecordConstructorArgs`` deep-copies a wrapper's arguments)."""
        return self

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
