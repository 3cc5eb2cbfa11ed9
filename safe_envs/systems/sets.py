"""Input sets of control- and disturbance-affine systems.

Every set is described by its support function σ(c) = max_{u ∈ U} ⟨c, u⟩ and a maximiser.
That is all a Hamiltonian of an affine system needs, so the Hamiltonian, the optimal inputs
and the saturation an environment applies all derive from the same object. Bounds are
callables of ``(state, params)`` so that a set can depend on the parameters β (control
authority) and, for the human's heading arc, on the state.

All methods are batched over leading dimensions and work on numpy, torch and JAX arrays
(through the array API), so the same description feeds the environments, the trainer and the
grid solver.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np

from safe_envs.systems.xp import array_namespace

Array = Any
BoundFn = Callable[[Array, Array], Array]


def wrap_angle(angle: Array) -> Array:
    """Map angles (arrays of any supported library, or Python numbers) to [−π, π)."""
    if isinstance(angle, (int, float)):
        return math.fmod(math.fmod(angle + math.pi, 2 * math.pi) + 2 * math.pi, 2 * math.pi) - math.pi
    xp = array_namespace(angle)
    return xp.remainder(angle + math.pi, 2 * math.pi) - math.pi


class InputSet(ABC):
    """A compact convex (or arc-shaped) set of inputs, possibly depending on state and β."""

    dim: int
    candidates_need_direction: bool = True
    """Whether ``candidates`` needs the direction (∇V) to include a maximiser. A box's vertices
    contain a maximiser of every linear function, so a box's candidates do not: a look-ahead
    filter over box inputs needs V alone, not ∇V."""

    @abstractmethod
    def support(self, direction: Array, state: Array, params: Array) -> Array:
        """σ(c) = max over the set of ⟨c, u⟩, shape (...,)."""

    @abstractmethod
    def maximizer(self, direction: Array, state: Array, params: Array) -> Array:
        """An input attaining the support value, shape (..., dim)."""

    @abstractmethod
    def project(self, inputs: Array, state: Array, params: Array) -> Array:
        """Saturate raw inputs into the set (what an actuator does), shape (..., dim)."""

    @abstractmethod
    def sample_dense(self, count: int, state: Array, params: Array) -> Array:
        """About ``count`` inputs covering the set (boundary included), shape (..., K, dim).

        Used to check the closed forms against brute force.
        """

    def empty_at(self, state: Array, params: Array) -> np.ndarray:
        """Where the set is empty (a box with low > high, a negative radius), shape (...,), bool.

        A set built from β can turn empty outside the β range it was written for; training
        widens that range (``param_margin``) and checks here first. The base class has no
        bounds to compare: never empty.
        """
        return np.zeros(np.shape(np.asarray(state))[:-1], dtype=bool)


_LEVEL_CHOICES: dict[int, np.ndarray] = {}  # dim → the (3^dim, dim) index grid of a box's candidates


def _as_numpy(*arrays: Array) -> list[np.ndarray]:
    return [np.asarray(a, dtype=np.float64) for a in arrays]


class Box(InputSet):
    """Axis-aligned box low ≤ u ≤ high."""

    candidates_need_direction = False

    def __init__(self, low: BoundFn, high: BoundFn, dim: int):
        self.low, self.high, self.dim = low, high, dim

    def _center_radius(self, state: Array, params: Array) -> tuple[Array, Array]:
        low, high = self.low(state, params), self.high(state, params)
        return (high + low) / 2, (high - low) / 2

    def support(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        center, radius = self._center_radius(state, params)
        return xp.sum(direction * center + radius * xp.abs(direction), axis=-1)

    def maximizer(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        center, radius = self._center_radius(state, params)
        return center + radius * xp.sign(direction)

    def empty_at(self, state: Array, params: Array) -> np.ndarray:
        low, high = np.asarray(self.low(state, params)), np.asarray(self.high(state, params))
        return np.broadcast_to(np.any(low > high, axis=-1), np.shape(np.asarray(state))[:-1])

    def project(self, inputs: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(inputs)
        # maximum/minimum, not clip: the same result, and array_api_compat's clip costs ~30 µs a call
        return xp.minimum(xp.maximum(inputs, self.low(state, params)), self.high(state, params))

    def candidates(self, direction: Array, state: Array, params: Array) -> np.ndarray:
        """The {low, centre, high}^dim grid (vertices, edge midpoints, centre), (..., 3^dim, dim)."""
        low, high = _as_numpy(self.low(state, params), self.high(state, params))
        # (..., 3, dim); concatenate, not np.stack, whose Python-level checks cost ~5 µs on a filter step
        levels = np.concatenate([low[..., None, :], ((low + high) / 2)[..., None, :], high[..., None, :]], axis=-2)
        if self.dim == 1:
            return levels  # the 3^1 grid is the levels themselves
        choice = _LEVEL_CHOICES.get(self.dim)
        if choice is None:
            grid = np.meshgrid(*([np.arange(3)] * self.dim), indexing="ij")
            choice = _LEVEL_CHOICES[self.dim] = np.stack([g.ravel() for g in grid], axis=-1)
        return levels[..., choice, np.arange(self.dim)]  # (..., 3^dim, dim)

    def sample_dense(self, count: int, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        per_axis = max(2, int(round(count ** (1 / self.dim))))
        grid = xp.linspace(0.0, 1.0, per_axis, dtype=state.dtype)
        mesh = xp.meshgrid(*([grid] * self.dim), indexing="ij")
        unit = xp.stack([xp.reshape(m, (-1,)) for m in mesh], axis=-1)  # (K, dim)
        low, high = self.low(state, params), self.high(state, params)
        return low[..., None, :] + unit * (high - low)[..., None, :]


def euclidean_norm(vectors: Array, keepdims: bool = False) -> Array:
    """‖v‖ over the last axis with a zero (not NaN) derivative at v = 0.

    A plain sqrt(Σv²) back-propagates 0 · ∞ = NaN at the origin, which the trainer meets where
    ∇V has no component along the inputs (at τ = 0, V = l ignores the velocities).
    """
    xp = array_namespace(vectors)
    squared = xp.sum(vectors**2, axis=-1, keepdims=keepdims)
    positive = squared > 0
    return xp.where(positive, xp.sqrt(xp.where(positive, squared, xp.ones_like(squared))), xp.zeros_like(squared))


class Ball(InputSet):
    """Euclidean ball ‖u − center‖ ≤ radius."""

    def __init__(self, radius: BoundFn, dim: int, center: BoundFn | None = None):
        self.radius, self.dim, self.center = radius, dim, center

    def _center(self, state: Array, params: Array, like: Array) -> Array:
        xp = array_namespace(like)
        if self.center is None:
            return xp.zeros(like.shape[:-1] + (self.dim,), dtype=like.dtype)
        return self.center(state, params)

    def empty_at(self, state: Array, params: Array) -> np.ndarray:
        radius = np.asarray(self.radius(state, params))
        radius = radius[..., 0] if radius.ndim == np.ndim(np.asarray(state)) else radius
        return np.broadcast_to(radius < 0, np.shape(np.asarray(state))[:-1])

    def center_at(self, state: Array, params: Array, like: Array) -> Array:
        """The centre at (state, β), shape (..., dim): zeros shaped and typed like the inputs ``like``
        (..., dim) when the ball was given no centre."""
        return self._center(state, params, like)

    def support(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        center = self._center(state, params, direction)
        norm = euclidean_norm(direction)
        return xp.sum(direction * center, axis=-1) + self.radius(state, params)[..., 0] * norm

    def maximizer(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        center = self._center(state, params, direction)
        norm = euclidean_norm(direction, keepdims=True)
        unit = direction / xp.where(norm > 0, norm, xp.ones_like(norm))
        return center + self.radius(state, params) * unit

    def project(self, inputs: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(inputs)
        center = self._center(state, params, inputs)
        offset = inputs - center
        norm = euclidean_norm(offset, keepdims=True)
        radius = self.radius(state, params)
        scale = xp.where(norm > radius, radius / xp.where(norm > 0, norm, xp.ones_like(norm)), 1.0)
        return center + offset * scale

    def candidates(self, direction: Array, state: Array, params: Array, count: int = 8) -> np.ndarray:
        """The maximiser along ``direction``, ``count − 1`` boundary points around it and the centre,
        (..., count + 1, dim)."""
        if self.dim != 2:
            raise NotImplementedError("candidates are implemented for 2D balls")
        (direction,) = _as_numpy(direction)
        best = np.asarray(self.maximizer(direction, state, params), dtype=np.float64)
        center = np.asarray(self._center(state, params, direction), dtype=np.float64)
        radius = np.asarray(self.radius(state, params), dtype=np.float64)[..., None, :]
        heading = np.arctan2(best[..., 1] - center[..., 1], best[..., 0] - center[..., 0])[..., None]
        around = heading + np.linspace(0.0, 2 * math.pi, count, endpoint=False)[1:] if count > 1 else heading[..., :0]
        ring = center[..., None, :] + radius * np.stack([np.cos(around), np.sin(around)], axis=-1)
        return np.concatenate([best[..., None, :], ring, center[..., None, :]], axis=-2)

    def sample_dense(self, count: int, state: Array, params: Array) -> Array:
        if self.dim != 2:
            raise NotImplementedError("dense sampling is implemented for 2D balls")
        xp = array_namespace(state)
        rings = max(2, int(math.sqrt(count / 8)))
        angles = xp.linspace(-math.pi, math.pi, 8 * rings, dtype=state.dtype)
        fractions = xp.linspace(0.0, 1.0, rings, dtype=state.dtype)
        frac, ang = xp.meshgrid(fractions, angles, indexing="ij")
        unit = xp.stack([xp.reshape(frac * xp.cos(ang), (-1,)), xp.reshape(frac * xp.sin(ang), (-1,))], axis=-1)
        center = self._center(state, params, state[..., :2])
        return center[..., None, :] + self.radius(state, params)[..., None, :] * unit


class HeadingArc(InputSet):
    """Velocities of fixed speed whose heading lies within ±half_width of a centre heading.

    Models a walker that moves at constant speed and picks its heading from an interval
    centred on a (state-dependent) preferred direction. Not convex, but its support function
    has a closed form: the best heading is the direction itself, clipped to the arc.
    """

    dim = 2

    def __init__(self, speed: float, center_heading: BoundFn, half_width: BoundFn):
        self.speed, self.center_heading, self.half_width = speed, center_heading, half_width

    def empty_at(self, state: Array, params: Array) -> np.ndarray:
        half_width = np.asarray(self.half_width(state, params))
        return np.broadcast_to(half_width < 0, np.shape(np.asarray(state))[:-1])

    def _best_heading(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        center = self.center_heading(state, params)
        width = self.half_width(state, params)
        # a zero direction has no heading (every input attains σ = 0): keep atan2's gradient finite there
        flat = (xp.abs(direction[..., 0]) + xp.abs(direction[..., 1])) < 1e-12
        offset = wrap_angle(
            xp.atan2(direction[..., 1], xp.where(flat, direction[..., 0] + 1e-12, direction[..., 0])) - center
        )
        return center + xp.clip(offset, -width, width)

    def support(self, direction: Array, state: Array, params: Array) -> Array:
        return xp_dot(direction, self.maximizer(direction, state, params))

    def maximizer(self, direction: Array, state: Array, params: Array) -> Array:
        xp = array_namespace(direction)
        heading = self._best_heading(direction, state, params)
        return self.speed * xp.stack([xp.cos(heading), xp.sin(heading)], axis=-1)

    def project(self, inputs: Array, state: Array, params: Array) -> Array:
        # The nearest point of the arc to a velocity is at the clipped heading of that velocity.
        return self.maximizer(inputs, state, params)

    def candidates(self, direction: Array, state: Array, params: Array, count: int = 5) -> np.ndarray:
        """The maximiser and ``count`` headings spread over the arc, (..., count + 1, 2)."""
        best = np.asarray(self.maximizer(direction, state, params), dtype=np.float64)
        spread = np.asarray(self.sample_dense(count, np.asarray(state, dtype=np.float64), params), dtype=np.float64)
        return np.concatenate([best[..., None, :], spread], axis=-2)

    def sample_dense(self, count: int, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        fractions = xp.linspace(-1.0, 1.0, count, dtype=state.dtype)
        heading = self.center_heading(state, params)[..., None] + fractions * self.half_width(state, params)[..., None]
        return self.speed * xp.stack([xp.cos(heading), xp.sin(heading)], axis=-1)


def xp_dot(a: Array, b: Array) -> Array:
    """Batched inner product over the last axis."""
    xp = array_namespace(a)
    return xp.sum(a * b, axis=-1)
