"""The look-ahead's ingredients: the dynamics' terms at its states and the input sets' candidates.

The look-ahead (:meth:`SafetyFilter.decide <filters.guard.decision.SafetyFilter.decide>` with
``method="lookahead"``) scores candidate controls by their worst successor margin over candidate
disturbances, the successors being x + h (f0 + G u + D d). :func:`affine_terms` computes f0, Gᵀ
and Dᵀ (and the clamped β) once per decision, for both of its queries; :func:`set_candidates`
lists an input set's candidates along a direction and :func:`candidate_inputs` the look-ahead's
controls and disturbances; :func:`lookahead_successors` steps every (control, disturbance) pair;
:func:`beyond_declared_faces` scores the successors that leave the state box through a face the
system declares unsafe beyond, and :func:`near_declared_faces` finds the states near one.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "AffineTerms",
    "affine_terms",
    "beyond_declared_faces",
    "box_samples",
    "candidate_inputs",
    "lookahead_successors",
    "near_declared_faces",
    "set_candidates",
]


class AffineTerms(NamedTuple):
    """The look-ahead's dynamics at its states: f0 (n, s), Gᵀ (n, m, s), Dᵀ (n, k, s) or None, and
    the clamped β (n, p) its successors are queried at; computed once for a decision's queries."""

    drift: np.ndarray
    control_matrix: np.ndarray
    disturbance_matrix: np.ndarray | None
    clamped_params: np.ndarray

    def take(self, rows: np.ndarray) -> AffineTerms:
        disturbance = None if self.disturbance_matrix is None else self.disturbance_matrix[rows]
        return AffineTerms(self.drift[rows], self.control_matrix[rows], disturbance, self.clamped_params[rows])


def affine_terms(system: Any, states: np.ndarray, params: np.ndarray) -> AffineTerms:
    """ẋ = f0 + G u + D d at ``states``: the three terms once per state, as the successors need
    them, and β clamped to the trained range, as the filter's other queries clamp it."""
    drift = np.asarray(system.drift(states, params), dtype=np.float64)
    control_matrix = np.asarray(system.control_matrix(states, params), dtype=np.float64).swapaxes(-1, -2)
    disturbance_matrix = None
    if system.has_disturbance:
        disturbance = np.asarray(system.disturbance_matrix(states, params), dtype=np.float64)
        disturbance_matrix = disturbance.swapaxes(-1, -2)
    # maximum/minimum, not np.clip: the same numbers, a fifth of the cost on a few rows
    clamped = np.minimum(np.maximum(params, system.beta_low), system.beta_high)
    return AffineTerms(drift, control_matrix, disturbance_matrix, clamped)


def set_candidates(input_set: Any, direction: np.ndarray | None, states: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(n, K, dim): the maximiser along ``direction`` first (where one is given), then the set's
    own candidates (its extreme points)."""
    extremes = np.asarray(input_set.candidates(direction, states, params), dtype=np.float64)
    if direction is None:
        return extremes
    best = np.asarray(input_set.maximizer(direction, states, params), dtype=np.float64)
    return np.concatenate([best[:, None], extremes], axis=1)


def beyond_declared_faces(system: Any, threshold: float, states: np.ndarray, margins: np.ndarray) -> np.ndarray:
    """``margins`` (...,) of ``states`` (..., n), those of states beyond a face of the box that the
    system declares unsafe beyond (its ``unsafe_beyond_bounds``) lowered below ``threshold`` by
    their distance beyond it (in the state's units): a candidate that leaves the box there fails
    the look-ahead's test, and among candidates that all leave, the one that leaves least scores
    best. The identity for a system that declares none (every shipped one), where beyond the box
    the network extrapolates."""
    limits = system.unsafe_beyond_limits
    if limits is None:
        return margins
    low, high = limits
    beyond = np.maximum(np.maximum(low - states, states - high), 0.0).max(axis=-1)
    return np.where(beyond > 0, np.minimum(margins, min(float(threshold), 0.0) - beyond), margins)


def candidate_inputs(
    system: Any,
    sign: float,
    gradient_free: bool,
    states: np.ndarray,
    params: np.ndarray,
    gradient: np.ndarray | None,
    policy: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Controls (n, K, m): the policy's (projected, first, if given), u*(∇V), the control set's
    extreme points; disturbances (n, J, k): d*(∇V) and the disturbance set's extreme points (None
    without a disturbance). ``sign``: +1 where safety keeps V high (avoid), −1 where it keeps V low
    (reach). Without ``gradient`` (box sets only, ``gradient_free``) the extreme points alone,
    which contain u*(∇V) and d*(∇V) whatever ∇V is."""
    if gradient is None:
        if not gradient_free:
            raise ValueError("the look-ahead over non-box input sets needs ∇V")
        control_direction = disturbance_direction = None
    else:
        control_direction = sign * np.asarray(system.control_effect(states, gradient, params))
        disturbance_direction = (
            -sign * np.asarray(system.disturbance_effect(states, gradient, params)) if system.has_disturbance else None
        )
    controls = set_candidates(system.control_set, control_direction, states, params)
    if policy is not None:
        finite = np.isfinite(policy).all(axis=1, keepdims=True)
        policy = np.where(finite, policy, controls[:, 0])  # NaN: scored as u* (or the first vertex)
        own = np.asarray(system.control_set.project(policy.astype(np.float64), states, params), dtype=np.float64)
        controls = np.concatenate([own[:, None], controls], axis=1)
    if not system.has_disturbance:
        return controls, None
    return controls, set_candidates(system.disturbance_set, disturbance_direction, states, params)


def lookahead_successors(
    system: Any,
    lookahead_time: float,
    states: np.ndarray,
    controls: np.ndarray,
    disturbances: np.ndarray | None,
    terms: AffineTerms,
) -> np.ndarray:
    """The state after ``lookahead_time`` for every (control, disturbance) pair, (n, K, J, s):
    x + h (f0 + G u + D d), wrapped."""
    # matmul, not einsum: the same sums, without einsum's ~10 µs of parsing per call
    rate = terms.drift[:, None, None, :] + np.matmul(controls, terms.control_matrix)[:, :, None, :]
    if disturbances is not None:
        rate = rate + np.matmul(disturbances, terms.disturbance_matrix)[:, None, :, :]
    return system.wrap_state(states[:, None, None, :] + lookahead_time * rate)


def near_declared_faces(system: Any, band: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Whether each state (N, n) lies within ``band`` (per coordinate) of a face the system
    declares unsafe beyond, or beyond it: there the look-ahead tests the policy's action whatever
    V says, since V does not see the face."""
    low, high = system.unsafe_beyond_limits
    return np.any((states >= high - band) | (states <= low + band), axis=-1)


def box_samples(system: Any, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` states and β drawn uniformly from the system's box (the bands' samples)."""
    rng = np.random.default_rng(seed)
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    return states, rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
