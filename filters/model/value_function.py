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
from filters.model.query_options import QueryOptions
from filters.model.shipped_models import shipped_models_dir
from safe_envs.scenarios import get_system, is_scenario, scenario_names
from safe_envs.systems import ControlAffineSystem

MODELS_DIR = shipped_models_dir()
#: on an accelerator, batches are evaluated through torch in chunks of this size, so memory stays
#: bounded whatever N is (on the CPU every query takes the numpy copy, see ValueFunction)
CHUNK = 16_384
#: torch's value+gradient keeps every layer's cosines for the backward pass, so its chunks are smaller
GRADIENT_CHUNK = 2_048
FLOAT32_LIMIT = 3.0e38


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
    "QueryOptions",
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
    """V(x, τ; β) with its gradient and the optimal inputs it implies, batched over states.

    Every query method takes ``(states, params, horizon=None)``; ``horizon`` is the time-to-go τ,
    one number for all states or an array with one per state (None: the model's horizon T).
    What a query does with β outside
    the trained range and with states beyond the trained box is set by :attr:`options`, one
    frozen :class:`QueryOptions` (by default both raise). :meth:`with_options` returns a view
    with other options: a ValueFunction that shares this one's network and numpy copy, made
    without copying either. A caller that queries often builds its view once::

        query = vf.with_options(clamp_params=True, outside_states="extrapolate")
        query.value(states, params)

    The options live on the object rather than in each call so that the five query methods do
    not repeat them, and so that code which must not import ``filters`` (``safe_envs``) can
    still choose them, by calling ``with_options`` on the value function it is handed.
    """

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
        self.options = QueryOptions()
        #: for a view (see :meth:`with_options`), the value function whose network it shares
        self._viewed: ValueFunction | None = None
        self._views: dict[tuple, ValueFunction] = {}  # the answers of with_options, by request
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

    # ----- query options ----------------------------------------------------------------
    def with_options(self, options: QueryOptions | None = None, /, **changes: Any) -> ValueFunction:
        """This value function with other query options: ``options`` (default: the current ones)
        with ``changes`` applied, e.g. ``vf.with_options(clamp_params=True)``.

        The result is a view that shares the network and its numpy copy (no weights are copied),
        or this object itself where the options do not change. Each request is answered once and
        remembered, so a caller handed the value function anew at every step (as ``safe_envs``
        is) gets the same view back for the cost of a dictionary lookup.
        """
        # the values' types are part of the key: True == 1, but clamp_params=1 is refused
        key = (options, *changes.items(), *map(type, changes.values()))
        try:
            return self._views[key]
        except (KeyError, TypeError):  # TypeError: an unhashable option, refused below
            pass
        if options is None:
            options = self.options
        elif not isinstance(options, QueryOptions):
            raise TypeError(f"options must be a QueryOptions (filters.model.query_options), got {options!r}")
        if changes:
            options = options.replace(**changes)
        if options == self.options:
            view = self
        else:
            view = object.__new__(type(self))
            view.__dict__.update(self.__dict__)
            view.options, view._views = options, {}
            view._viewed = self if self._viewed is None else self._viewed
        self._views[key] = view
        return view

    # ----- input checks -----------------------------------------------------------------
    def _prepare(
        self, states: Any, params: Any, horizon: float | np.ndarray | None
    ) -> tuple[np.ndarray, float | np.ndarray, np.ndarray]:
        """Checked float64 (wrapped states (N, n), τ, params (N, p)) under :attr:`options`; cheap
        for one state, it runs every step."""
        options = self.options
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
            params = self._checked_values(states, params, options.clamp_params)
        states = self.system.wrap_state(states)
        if options.outside_states != "extrapolate":
            states = self._check_domain(states, options.outside_states)
        return states, self.check_horizon(horizon, states.shape[0]), params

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
                    "query through with_options(clamp_params=True) to clamp"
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
            f"[{self.system.state_low[column]:g}, {self.system.state_high[column]:g}]; query through "
            "with_options(outside_states='clamp') to clamp it to the box, or 'extrapolate' to use the network beyond it"
        )

    def check_horizon(self, horizon: Any, count: int | None = None) -> float | np.ndarray:
        """The time-to-go τ a query uses: the model's horizon for None, else ``horizon`` checked
        to be a number in [0, T], or, where ``count`` states are queried, an array of ``count``
        such numbers (one time-to-go per state, e.g. the points of a predicted path)."""
        if horizon is None:
            return self.horizon
        if isinstance(horizon, (bool, str, bytes)):
            raise TypeError(f"horizon must be a number (the time-to-go in s), got {horizon!r}")
        if np.ndim(horizon) == 0:
            tau = float(horizon)
            if not (0.0 <= tau <= self.horizon + 1e-9) or math.isnan(tau):
                raise ValueError(f"horizon {tau:g} is outside the trained range [0, {self.horizon:g}]")
            return tau
        tau = _float_array("horizon", horizon)
        if count is None or tau.shape != (count,):
            expected = "a number" if count is None else f"a number or an array of shape ({count},), one per state"
            raise TypeError(f"horizon must be {expected}, got shape {tau.shape}")
        outside = ~((tau >= 0.0) & (tau <= self.horizon + 1e-9))
        if np.any(outside):
            raise ValueError(f"horizon {tau[np.argmax(outside)]:g} is outside the trained range [0, {self.horizon:g}]")
        return tau

    def _tensors(self, states: np.ndarray, tau: float | np.ndarray, params: np.ndarray):
        to_tensor = lambda array: torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32, device=self.device)  # noqa: E731
        times = (
            torch.full((states.shape[0],), tau, dtype=torch.float32, device=self.device)
            if np.ndim(tau) == 0
            else to_tensor(tau)
        )
        return to_tensor(states), times, to_tensor(params)

    def _numpy_path(self) -> bool:
        """Whether queries go through the numpy copy (on the CPU) rather than torch (an accelerator)."""
        return self.numpy_network is not None

    def _chunks(self, count: int):
        return range(0, count, CHUNK)

    # ----- queries ----------------------------------------------------------------------
    def value(self, states: Any, params: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """V(x, τ; β), shape (N,)."""
        states, tau, params = self._prepare(states, params, horizon)
        return self.trusted_value(states, tau, params)

    def trusted_value(self, states: np.ndarray, tau: float, params: np.ndarray) -> np.ndarray:
        """V for float64 arrays already checked and wrapped (states (N, n), params (N, p)) and a τ
        from :meth:`check_horizon`, e.g. successors the filter computed from checked states: the
        per-call checks (and the options) are skipped."""
        if self._numpy_path():
            return self.numpy_network.value(states, tau, params)
        out = np.empty(len(states))
        with torch.inference_mode():
            for start in self._chunks(len(states)):
                times = tau if np.ndim(tau) == 0 else tau[start : start + CHUNK]
                part = self._tensors(states[start : start + CHUNK], times, params[start : start + CHUNK])
                out[start : start + CHUNK] = self.network(*part).double().cpu().numpy()
        return out

    def value_and_gradient_tensors(
        self, state: torch.Tensor, tau: torch.Tensor, beta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """V and ∂V/∂x for tensors already on the model's device (no input checks: for batched tools)."""
        return self.network.value_and_state_gradient(state, tau, beta, GRADIENT_CHUNK)

    def value_and_gradient(
        self, states: Any, params: Any, horizon: float | np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and ∂V/∂x (N, n) in physical units, from one network pass (in chunks for large N)."""
        states, tau, params = self._prepare(states, params, horizon)
        return self._value_and_gradient(states, tau, params)

    def _value_and_gradient(self, states: np.ndarray, tau: float, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._numpy_path():
            return self.numpy_network.value_and_gradient(states, tau, params)
        value, gradient = self.network.value_and_state_gradient(*self._tensors(states, tau, params), GRADIENT_CHUNK)
        return value.double().cpu().numpy(), gradient.double().cpu().numpy()

    def gradient(self, states: Any, params: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """∂V/∂x in physical units, shape (N, n)."""
        return self.value_and_gradient(states, params, horizon)[1]

    def optimal_control(self, states: Any, params: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """The control that is optimal for the problem (escape for avoid, steer in for reach), (N, m)."""
        states, tau, params = self._prepare(states, params, horizon)
        _, gradient = self._value_and_gradient(states, tau, params)
        return np.asarray(self.system.optimal_control(states, gradient, params), dtype=np.float64)

    def optimal_disturbance(self, states: Any, params: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """The worst-case disturbance, (N, k); a ValueError for systems without disturbance."""
        if not self.system.has_disturbance:
            raise ValueError(f"{self.scenario} has no disturbance")
        states, tau, params = self._prepare(states, params, horizon)
        _, gradient = self._value_and_gradient(states, tau, params)
        return np.asarray(self.system.optimal_disturbance(states, gradient, params), dtype=np.float64)

    def __getstate__(self) -> dict[str, Any]:
        """Pickles without the numpy copy (rebuilt on unpickling), for spawn-based workers; a view
        as the value function it views and its options, so that it shares that one's copy again."""
        if self._viewed is not None:
            return {"_viewed": self._viewed, "options": self.options}
        state = dict(self.__dict__)
        state["numpy_network"], state["_views"] = None, {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        viewed = state.get("_viewed")
        if viewed is not None:  # a view: the viewed value function is unpickled (complete) before it
            self.__dict__.update(viewed.__dict__)
            self.options, self._viewed, self._views = state["options"], viewed, {}
            return
        self.__dict__.update(state)
        self.numpy_network = self._numpy_copy()

    def __deepcopy__(self, memo: dict) -> ValueFunction:
        """A value function is immutable (frozen weights): copies share it (Gymnasium's
        ``RecordConstructorArgs`` deep-copies a wrapper's arguments)."""
        return self

    def __repr__(self) -> str:
        options = "" if self._viewed is None else f", options={self.options}"
        return f"ValueFunction(scenario={self.scenario!r}, horizon={self.horizon}, params={self.param_names}{options})"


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
