"""Loading and querying a trained parameter-conditioned value function (numpy in, numpy out).

A model is a folder with ``model.safetensors`` (the weights, loaded without unpickling) and
``model.json`` (scenario, system description, network shape, training configuration, code
version, validation metrics and, once certified, the certified level).
"""

from __future__ import annotations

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
from filters.model.query_checks import QueryChecks
from filters.model.query_options import QueryOptions, renamed_option_names
from filters.model.shipped_models import shipped_models_dir
from safe_envs.deprecation import renamed_attribute, renamed_keywords, renamed_method
from safe_envs.scenarios import get_system, is_scenario, scenario_names
from safe_envs.systems import ControlAffineSystem

MODELS_DIR = shipped_models_dir()
#: on an accelerator, batches are evaluated through torch in chunks of this size, so memory stays
#: bounded whatever N is (on the CPU every query takes the numpy copy, see ValueFunction)
CHUNK = 16_384
#: torch's value+gradient keeps every layer's cosines for the backward pass, so its chunks are smaller
GRADIENT_CHUNK = 2_048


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

        query = vf.with_options(clamp_beta=True, outside_states="extrapolate")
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
        #: the input checks every query runs (shapes, values, trained ranges), shared by the views
        self.checks = QueryChecks(self.system)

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
    def terminal_horizon(self) -> float | None:
        """T1 of the terminal model the network continues (time-marching: up to T1 the terminal
        model answers, beyond it the network; ``horizon`` is the whole T), None without one."""
        return self.network.terminal_horizon if self.network.terminal is not None else None

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.system.state_names

    @property
    def beta_names(self) -> tuple[str, ...]:
        return self.system.beta_names

    @property
    def state_bounds(self) -> np.ndarray:
        """(n, 2) array of [low, high] per state."""
        return np.stack([self.system.state_low, self.system.state_high], axis=1)

    @property
    def beta_bounds(self) -> np.ndarray:
        """(p, 2) array of [low, high] per parameter: the range the model was trained on."""
        return np.stack([self.system.beta_low, self.system.beta_high], axis=1)

    # the 0.1 names (safe_envs.deprecation), removed in 0.3
    param_names = renamed_attribute("param_names", "beta_names")
    param_bounds = renamed_attribute("param_bounds", "beta_bounds")
    checked_params = renamed_method("checked_params", "checked_beta")
    encoded_params = renamed_method("encoded_params", "encoded_beta")

    @property
    def problem(self) -> str:
        return self.system.problem

    @property
    def tube_sign(self) -> float:
        """+1 where the model's tube {V ≤ 0} is the unsafe set (avoid), −1 where it is the goal (reach):
        the sign that makes ``sign · V`` positive on the side the model's verdict calls good."""
        return 1.0 if self.system.problem == "avoid" else -1.0

    @property
    def certified_level(self) -> float | None:
        """The level δ with a probabilistic safety guarantee, where the model has been certified."""
        certification = self.metadata.get("certification")
        return None if certification is None else float(certification["level"])

    # ----- query options ----------------------------------------------------------------
    @property
    def original(self) -> ValueFunction:
        """The value function that this one views (see :meth:`with_options`), or this one where it
        is no view: the one model that all its views share, e.g. to tell models apart."""
        return self if self._viewed is None else self._viewed

    def with_options(self, options: QueryOptions | None = None, /, **changes: Any) -> ValueFunction:
        """This value function with other query options: ``options`` (default: the current ones)
        with ``changes`` applied, e.g. ``vf.with_options(clamp_beta=True)``.

        The result is a view that shares the network and its numpy copy (no weights are copied),
        or this object itself where the options do not change. Each request is answered once and
        remembered, so a caller handed the value function anew at every step (as ``safe_envs``
        is) gets the same view back for the cost of a dictionary lookup.
        """
        changes = renamed_option_names(changes)
        # the values' types are part of the key: True == 1, but clamp_beta=1 is refused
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
        """Checked float64 (wrapped states (N, n), τ, params (N, p)) under :attr:`options`."""
        return self.checks.prepare(states, params, horizon, self.options)

    def in_domain(self, states: Any) -> np.ndarray:
        """Whether each state (N, n) lies in the trained box (periodic coordinates always do)."""
        states = np.asarray(states, dtype=np.float64)
        checks = self.checks
        if states.shape[:-1] == (1,):  # the per-step path, on Python floats
            outside = any(
                v < low or v > high
                for v, low, high in zip(states[0].tolist(), checks.state_low_list, checks.state_high_list, strict=True)
            )
            return np.array([not outside])
        return ~np.any((states < checks.state_low) | (states > checks.state_high), axis=-1)

    def check_horizon(self, horizon: Any, count: int | None = None) -> float | np.ndarray:
        """The time-to-go τ a query uses: the model's horizon for None, else ``horizon`` checked
        to be a number in [0, T], or, where ``count`` states are queried, an array of ``count``
        such numbers (one time-to-go per state, e.g. the points of a predicted path)."""
        return self.checks.check_horizon(horizon, count)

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
    @renamed_keywords(params="beta")
    def value(self, states: Any, beta: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """V(x, τ; β), shape (N,)."""
        states, tau, beta = self._prepare(states, beta, horizon)
        return self.trusted_value(states, tau, beta)

    def checked_beta(self, params: Any, count: int) -> np.ndarray:
        """β (N, p) or (p,) for ``count`` states, checked as a query checks it (refused, or clamped
        under :attr:`options`): float64 (count, p), for :meth:`trusted_value`."""
        return self.checks.prepare_params(params, count, self.options)

    def checked_states(self, states: np.ndarray) -> np.ndarray:
        """Finite float64 states (N, n) wrapped and checked against the trained box under
        :attr:`options` (refused, clamped or left), for :meth:`trusted_value`."""
        return self.checks.placed_states(states, self.options)

    def encoded_beta(self, params: np.ndarray) -> np.ndarray | None:
        """The network's reading of checked β (N, p) (its ``param_encoding``), for a caller that
        queries many states per β (:meth:`trusted_value` then skips it); None on an accelerator."""
        if not self._numpy_path():
            return None
        return self.numpy_network.encode_params(params)

    def trusted_value(
        self, states: np.ndarray, tau: float, params: np.ndarray, encoded_beta: np.ndarray | None = None
    ) -> np.ndarray:
        """V for float64 arrays already checked and wrapped (states (N, n), params (N, p)) and a τ
        from :meth:`check_horizon`, e.g. successors the filter computed from checked states: the
        per-call checks (and the options) are skipped. ``encoded_beta``: :meth:`encoded_beta`
        of these β, where the caller keeps it."""
        if self._numpy_path():
            return self.numpy_network.value(states, tau, params, encoded_beta)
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

    @renamed_keywords(params="beta")
    def value_and_gradient(
        self, states: Any, beta: Any, horizon: float | np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and ∂V/∂x (N, n) in physical units, from one network pass (in chunks for large N)."""
        states, tau, beta = self._prepare(states, beta, horizon)
        return self._value_and_gradient(states, tau, beta)

    def _value_and_gradient(self, states: np.ndarray, tau: float, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._numpy_path():
            return self.numpy_network.value_and_gradient(states, tau, params)
        value, gradient = self.network.value_and_state_gradient(*self._tensors(states, tau, params), GRADIENT_CHUNK)
        return value.double().cpu().numpy(), gradient.double().cpu().numpy()

    @renamed_keywords(params="beta")
    def gradient(self, states: Any, beta: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """∂V/∂x in physical units, shape (N, n)."""
        return self.value_and_gradient(states, beta, horizon)[1]

    @renamed_keywords(params="beta")
    def optimal_control(self, states: Any, beta: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """The control that is optimal for the problem (escape for avoid, steer in for reach), (N, m)."""
        states, tau, beta = self._prepare(states, beta, horizon)
        _, gradient = self._value_and_gradient(states, tau, beta)
        return np.asarray(self.system.optimal_control(states, gradient, beta), dtype=np.float64)

    @renamed_keywords(params="beta")
    def optimal_disturbance(self, states: Any, beta: Any, horizon: float | np.ndarray | None = None) -> np.ndarray:
        """The worst-case disturbance, (N, k); a ValueError for systems without disturbance."""
        if not self.system.has_disturbance:
            raise ValueError(f"{self.scenario} has no disturbance")
        states, tau, beta = self._prepare(states, beta, horizon)
        _, gradient = self._value_and_gradient(states, tau, beta)
        return np.asarray(self.system.optimal_disturbance(states, gradient, beta), dtype=np.float64)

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
        return f"ValueFunction(scenario={self.scenario!r}, horizon={self.horizon}, beta={self.beta_names}{options})"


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
