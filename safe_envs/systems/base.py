"""One description per system: control- and disturbance-affine dynamics with β as inputs.

    ẋ = f0(x; β) + G(x; β) u + D(x; β) d,   u ∈ U(x; β),   d ∈ D(x; β),

with a target function l(x; β) whose sub-zero set is the unsafe set (``problem="avoid"``) or
the goal (``problem="reach"``). The parameters β are virtual states with zero dynamics: the
value function is conditioned on them. The Hamiltonian and the optimal inputs follow from the
support functions of the input sets, so no system writes its Hamiltonian by hand.

Sign conventions (time-to-go τ, V(x, 0; β) = l(x; β)):
  avoid: H = max_u min_d ⟨p, f⟩   (the control escapes, the disturbance attacks)
  reach: H = min_u max_d ⟨p, f⟩   (the control steers in, the disturbance pushes out)

A reach problem may also have a *constraint* g(x; β), g > 0 on the set to avoid on the way
(reach-avoid: reach {l ≤ 0} without touching {g > 0} before). Then V(x, 0) = max(l, g) and
V(x, τ) = min over the game of min_{s ≤ τ} max(l(x(s)), max_{r ≤ s} g(x(r))); the dynamic
programme V(x, τ + δ) = max(g, min(l, V(x + δf, τ))) gives the variational inequality
min(max(∂V/∂τ − H, V − l), V − g) = 0.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar, Literal

import numpy as np

from safe_envs.deprecation import adopt_renamed_class_attributes, renamed_attribute
from safe_envs.systems.sets import InputSet, wrap_angle
from safe_envs.systems.xp import array_namespace

#: the 0.1 class attribute names of a system's β, which a plugin may still write (0.1 → now)
RENAMED_CLASS_ATTRIBUTES = {
    "param_names": "beta_names",
    "param_bounds": "beta_bounds",
    "nominal_params": "nominal_beta",
}

Array = Any


class constant_bound:  # noqa: N801  (used like a function: constant_bound(3.0))
    """A bound callable that ignores state and β (e.g. the pursuer's fixed turn-rate limit); picklable."""

    def __init__(self, value: float, dim: int = 1):
        self.value, self.dim = float(value), int(dim)

    def __call__(self, state: Array, beta: Array) -> Array:
        xp = array_namespace(beta)
        return xp.full(beta.shape[:-1] + (self.dim,), self.value, dtype=beta.dtype)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def _json_ready(value: Any) -> Any:
    """Tuples become lists and numpy scalars plain numbers, as a JSON round trip would give them."""
    if isinstance(value, (tuple, list)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


class ControlAffineSystem(ABC):
    """Base class: subclasses give names, bounds, f0, G, D, the input sets and l.

    A subclass is a dataclass whose fields are its physical constants (speeds, input bounds,
    radii): they are data, serialised whole into a model's metadata by :meth:`constants`, and a
    model trained with other constants is refused on loading. Names, bounds, horizon and problem
    stay class attributes; the input sets are built from the constants in ``__post_init__``.
    """

    name: str
    state_names: tuple[str, ...]
    beta_names: tuple[str, ...]
    control_names: tuple[str, ...]
    disturbance_names: tuple[str, ...] = ()
    state_bounds: tuple[tuple[float, float], ...]
    beta_bounds: tuple[tuple[float, float], ...]
    nominal_beta: tuple[float, ...]
    periodic_dims: tuple[int, ...] = ()
    # (state index, param index) pairs: states a network may read measured from a parameter
    # (``relative_inputs``), as the human's tube is a disc around the parameter p_H
    state_origins: tuple[tuple[int, int], ...] = ()
    # faces of the state box beyond which the look-ahead filter counts a state unsafe: one (low,
    # high) pair of booleans per state, () for none (the default: beyond the box the network
    # extrapolates, which is right where far away means safe, as Air3D's distances)
    unsafe_beyond_bounds: tuple[tuple[bool, bool], ...] = ()
    horizon: float
    problem: Literal["avoid", "reach"]
    control_set: InputSet
    disturbance_set: InputSet | None = None
    # constants added after models were shipped, with the value those models were trained at: a
    # model's record that lacks one reads as holding that value (:meth:`recorded_constants`)
    legacy_constants: ClassVar[dict[str, Any]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        adopt_renamed_class_attributes(cls, RENAMED_CLASS_ATTRIBUTES)

    # the 0.1 names of β's attributes (safe_envs.deprecation), removed in 0.3
    param_names = renamed_attribute("param_names", "beta_names")
    param_bounds = renamed_attribute("param_bounds", "beta_bounds")
    nominal_params = renamed_attribute("nominal_params", "nominal_beta")
    param_low = renamed_attribute("param_low", "beta_low")
    param_high = renamed_attribute("param_high", "beta_high")
    param_dim = renamed_attribute("param_dim", "beta_dim")

    # ----- what a subclass provides -------------------------------------------------------
    @abstractmethod
    def drift(self, state: Array, beta: Array) -> Array:
        """f0(x; β), shape (..., n)."""

    @abstractmethod
    def control_matrix(self, state: Array, beta: Array) -> Array:
        """G(x; β), shape (..., n, m)."""

    def disturbance_matrix(self, state: Array, beta: Array) -> Array:
        """D(x; β), shape (..., n, k); systems without disturbance keep the default."""
        raise NotImplementedError(f"{self.name} has no disturbance")

    @abstractmethod
    def target(self, state: Array, beta: Array) -> Array:
        """l(x; β), shape (...,); ≤ 0 on the target (unsafe or goal) set."""

    def constraint(self, state: Array, beta: Array) -> Array:
        """g(x; β), shape (...,); > 0 on the set a reach-avoid problem must not touch on the way."""
        raise NotImplementedError(f"{self.name} has no constraint")

    @property
    def has_constraint(self) -> bool:
        """Whether the problem is reach-avoid (a subclass that overrides :meth:`constraint` has one)."""
        return type(self).constraint is not ControlAffineSystem.constraint

    #: the β encodings (besides "raw") a value network may read; "system" is the one every system has
    network_encodings: tuple[str, ...] = ("system",)

    def network_params(self, beta: Array, encoding: str = "system") -> Array:
        """β as a value network with ``param_encoding=encoding`` reads it; the identity here.

        A system whose V depends on a parameter through a steep function of it overrides this to
        feed that function instead (the human's belief through its arc width, which falls from
        2.0 to 0.8 rad between b = 0.85 and 0.95), so the network need not resolve the step. It
        may name further encodings in :attr:`network_encodings`; a stored model records which it
        reads, so a new encoding never changes what an older model sees.
        """
        self.check_network_encoding(encoding)
        return beta

    def beta_within_reach_of_opponent(self, beta: np.ndarray, steps: int) -> np.ndarray:
        """The β to plan against over the next ``steps`` env steps, (N, p) for β (N, p).

        Most β change only by the outside world (a schedule, an engine failure): the identity. A
        system whose opponent moves β by its own admitted inputs (the human's headings move the
        robot's belief) returns the β, among those the opponent can produce within ``steps``
        steps, whose tube contains every other's, so that a check against it covers them all.
        """
        return beta

    def check_network_encoding(self, encoding: str) -> None:
        """Raise ValueError naming the choices when this system has no β encoding of that name."""
        if encoding not in self.network_encodings:
            raise ValueError(
                f"{self.name} has no β encoding {encoding!r}; param_encoding must be one of "
                f"{('raw', *self.network_encodings)}"
            )

    @property
    def network_param_bounds(self) -> tuple[tuple[float, float], ...]:
        """Bounds of :meth:`network_params` ("system" encoding) over the parameter box."""
        return tuple(tuple(bound) for bound in self.beta_bounds)

    def network_param_bounds_for(self, encoding: str) -> tuple[tuple[float, float], ...]:
        """Bounds of :meth:`network_params` in the given encoding (for the input normalisation)."""
        self.check_network_encoding(encoding)
        return self.network_param_bounds

    def params_from_network(self, network_params: Array) -> Array:
        """The β whose :meth:`network_params` are these (its inverse; it reads the leading
        features, those of the "system" encoding, which every other encoding starts with);
        training uses it to sample evenly over what the network reads. The identity here."""
        if type(self).network_params is not ControlAffineSystem.network_params:
            raise NotImplementedError(f"{self.name} overrides network_params but not its inverse params_from_network")
        return network_params

    def terminal_value(self, state: Array, beta: Array) -> Array:
        """V(x, 0; β): l, or max(l, g) for a reach-avoid problem."""
        target = self.target(state, beta)
        if not self.has_constraint:
            return target
        xp = array_namespace(state)
        return xp.maximum(target, self.constraint(state, beta))

    def constants(self) -> dict[str, Any]:
        """Every physical constant (the dataclass fields), JSON-ready; stored in a model's metadata."""
        if not dataclasses.is_dataclass(self):
            return {}
        return {
            f.name: _json_ready(getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.metadata.get("constant", True)
        }

    def recorded_constants(self, recorded: dict[str, Any]) -> dict[str, Any]:
        """The constants a model's record holds, with those of :attr:`legacy_constants` it predates
        filled in at the value it was trained at."""
        return {**self.legacy_constants, **recorded}

    # ----- derived, generic ---------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def beta_dim(self) -> int:
        return len(self.beta_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)

    @property
    def disturbance_dim(self) -> int:
        return len(self.disturbance_names)

    @property
    def has_disturbance(self) -> bool:
        return self.disturbance_set is not None

    @property
    def game_sign(self) -> float:
        """+1 where the control maximises ⟨p, f⟩ (avoid), −1 where it minimises (reach)."""
        return 1.0 if self.problem == "avoid" else -1.0

    def dynamics(self, state: Array, control: Array, disturbance: Array | None, beta: Array) -> Array:
        """ẋ = f0 + G u + D d, shape (..., n)."""
        xp = array_namespace(state)
        rate = self.drift(state, beta) + xp.sum(self.control_matrix(state, beta) * control[..., None, :], axis=-1)
        if self.has_disturbance and disturbance is not None:
            rate = rate + xp.sum(self.disturbance_matrix(state, beta) * disturbance[..., None, :], axis=-1)
        return rate

    def euler_step(self, state: Array, control: Array, disturbance: Array | None, beta: Array, dt: float) -> Array:
        """The state after one explicit Euler step of length ``dt``, periodic coordinates wrapped:
        the one integration step of the library, taken by the envs, the vector envs, the
        falsifier's closed loop and the rollout validation alike, so that they step the same
        dynamics with the same operations (the same bits)."""
        return self.wrap_state(state + dt * self.dynamics(state, control, disturbance, beta))

    def control_effect(self, state: Array, costate: Array, beta: Array) -> Array:
        """Gᵀp, shape (..., m): ⟨p, ẋ⟩ changes by ⟨Gᵀp, u⟩ with the control u (for filters and metrics
        that score controls against a costate, e.g. a grid's gradient)."""
        xp = array_namespace(costate)
        return xp.sum(self.control_matrix(state, beta) * costate[..., :, None], axis=-2)

    def disturbance_effect(self, state: Array, costate: Array, beta: Array) -> Array:
        """Dᵀp, shape (..., k): ⟨p, ẋ⟩ changes by ⟨Dᵀp, d⟩ with the disturbance d."""
        xp = array_namespace(costate)
        return xp.sum(self.disturbance_matrix(state, beta) * costate[..., :, None], axis=-2)

    def hamiltonian(self, state: Array, costate: Array, beta: Array) -> Array:
        """H(x, p; β) of the problem's game, shape (...,)."""
        xp = array_namespace(costate)
        s = self.game_sign
        value = xp.sum(costate * self.drift(state, beta), axis=-1)
        value = value + s * self.control_set.support(s * self.control_effect(state, costate, beta), state, beta)
        if self.has_disturbance:
            direction = -s * self.disturbance_effect(state, costate, beta)
            value = value - s * self.disturbance_set.support(direction, state, beta)
        return value

    def optimal_control(self, state: Array, costate: Array, beta: Array) -> Array:
        """u* attaining the Hamiltonian, shape (..., m)."""
        s = self.game_sign
        return self.control_set.maximizer(s * self.control_effect(state, costate, beta), state, beta)

    def optimal_disturbance(self, state: Array, costate: Array, beta: Array) -> Array:
        """d* attaining the Hamiltonian, shape (..., k)."""
        if not self.has_disturbance:
            raise ValueError(f"{self.name} has no disturbance")
        s = self.game_sign
        return self.disturbance_set.maximizer(-s * self.disturbance_effect(state, costate, beta), state, beta)

    def max_rate_magnitudes(self, state: Array, beta: Array) -> Array:
        """max over inputs of |ẋ_i|, per dimension (the dissipation a Lax–Friedrichs grid scheme needs)."""
        xp = array_namespace(state)
        rate = xp.abs(self.drift(state, beta))
        matrix = self.control_matrix(state, beta)  # (..., n, m)
        n = self.state_dim
        eye = xp.eye(n, dtype=state.dtype)
        for i in range(n):
            row = matrix[..., i, :]
            reach = xp.maximum(self.control_set.support(row, state, beta), self.control_set.support(-row, state, beta))
            rate = rate + eye[i] * xp.abs(reach)[..., None]
        if self.has_disturbance:
            matrix = self.disturbance_matrix(state, beta)
            for i in range(n):
                row = matrix[..., i, :]
                reach = xp.maximum(
                    self.disturbance_set.support(row, state, beta),
                    self.disturbance_set.support(-row, state, beta),
                )
                rate = rate + eye[i] * xp.abs(reach)[..., None]
        return rate

    def canonical_state(self, state: Array) -> Array:
        """The state in the coordinates a value function of this system reads, (..., n).

        By default the wrapped state. A system with a symmetry (dynamics and l invariant under a
        translation, say) maps every state to one representative of its class, so that a state
        that drifted out of the trained box is still read where the network was trained.
        """
        return self.wrap_state(state)

    def wrap_state(self, state: Array) -> Array:
        """Bring periodic coordinates back to [−π, π)."""
        if not self.periodic_dims:
            return state
        if isinstance(state, np.ndarray):  # the per-step path of envs and filters: no array-API dispatch
            if state.shape[:-1] in ((), (1,)) and state.dtype == np.float64:
                # one state: the same IEEE operations on Python floats (Python's % is numpy's
                # remainder, bit for bit), ~4× cheaper than numpy calls on three numbers
                row = state.reshape(-1).tolist()
                for i in self.periodic_dims:
                    row[i] = (row[i] + math.pi) % (2 * math.pi) - math.pi
                return np.array(row if state.ndim == 1 else [row])
            wrapped = np.array(state, dtype=np.result_type(state, np.float64))
            for i in self.periodic_dims:
                column = wrapped[..., i]
                column += math.pi
                np.remainder(column, 2 * math.pi, out=column)
                column -= math.pi
            return wrapped
        xp = array_namespace(state)
        columns = [
            wrap_angle(state[..., i]) if i in self.periodic_dims else state[..., i] for i in range(self.state_dim)
        ]
        return xp.stack(columns, axis=-1)

    # ----- bounds as arrays ---------------------------------------------------------------
    @functools.cached_property
    def state_low(self) -> np.ndarray:
        return _read_only(np.array([b[0] for b in self.state_bounds], dtype=np.float64))

    @functools.cached_property
    def state_high(self) -> np.ndarray:
        return _read_only(np.array([b[1] for b in self.state_bounds], dtype=np.float64))

    @functools.cached_property
    def beta_low(self) -> np.ndarray:
        return _read_only(np.array([b[0] for b in self.beta_bounds], dtype=np.float64))

    @functools.cached_property
    def beta_high(self) -> np.ndarray:
        return _read_only(np.array([b[1] for b in self.beta_bounds], dtype=np.float64))

    @functools.cached_property
    def unsafe_beyond_limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The state box's faces of :attr:`unsafe_beyond_bounds` as (low, high) arrays (n,): the
        bound where a face is declared, −inf / +inf where not; None where none is."""
        faces = self.unsafe_beyond_bounds
        if not faces:
            return None
        try:
            pairs = [(bool(low), bool(high)) for low, high in faces]
        except (TypeError, ValueError):
            raise ValueError(
                f"{self.name}.unsafe_beyond_bounds must be one (low, high) pair of booleans per state, got {faces!r}"
            ) from None
        if len(pairs) != self.state_dim or any(not isinstance(v, (bool, np.bool_)) for pair in faces for v in pair):
            raise ValueError(
                f"{self.name}.unsafe_beyond_bounds must be one (low, high) pair of booleans per state "
                f"({', '.join(self.state_names)}), got {faces!r}"
            )
        periodic = [self.state_names[i] for i in self.periodic_dims if any(pairs[i])]
        if periodic:
            raise ValueError(f"{self.name}.unsafe_beyond_bounds declares a face of periodic {', '.join(periodic)}")
        if not any(low or high for low, high in pairs):
            return None
        low = np.where([p[0] for p in pairs], self.state_low, -np.inf)
        high = np.where([p[1] for p in pairs], self.state_high, np.inf)
        return _read_only(low), _read_only(high)

    def describe(self) -> dict[str, Any]:
        """Everything a model's metadata records about the system."""
        return {
            "scenario": self.name,
            "problem": self.problem,
            "state_names": list(self.state_names),
            "param_names": list(self.beta_names),
            "control_names": list(self.control_names),
            "disturbance_names": list(self.disturbance_names),
            "state_bounds": [list(b) for b in self.state_bounds],
            "param_bounds": [list(b) for b in self.beta_bounds],
            "nominal_params": list(self.nominal_beta),
            "periodic_dims": list(self.periodic_dims),
            "horizon": self.horizon,
            "constants": self.constants(),
            **({"constraint": "reach-avoid"} if self.has_constraint else {}),
        }
