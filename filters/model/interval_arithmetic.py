"""Interval arithmetic in float64, rounded outward: the elementary pieces of the sound bounds.

Every function returns an enclosure, in exact real arithmetic, of its operation's range over the
input intervals, widened so that the rounding of its own computation never makes it unsound:

* every elementary IEEE operation (+, −, ×, ÷, √) is correctly rounded, so one ``nextafter`` away
  from the bound covers it (:func:`down`, :func:`up`);
* a dot product of length n computed in any order (BLAS blocking and FMA included) differs from
  the exact one by at most γ_n |x|ᵀ|y| with γ_n = n u / (1 − n u) and u = 2⁻⁵³ (Higham, *Accuracy
  and Stability of Numerical Algorithms*, §3.1): :func:`interval_affine` adds that term to the
  radius and scales the radius by (1 + 4 γ) for the rounding of the radius's own products and
  sums, plus an absolute 2⁻¹⁰⁰⁰ per term against underflow;
* numpy's float64 sin and cos (glibc, or SVML where numpy uses it) err by at most 4 ulp: every
  sine and cosine interval is widened by 16 · 2⁻⁵³ (≥ 4 ulp of any number in [−1, 1]) and clipped
  to [−1, 1]. The critical-point test uses a slack of 10⁻¹² (1 + |lo| + |hi|), which covers the
  rounding of (z − π/2) / 2π: including a critical point that lies just outside only loosens the
  bound;
* :func:`sin_relaxation`: linear bounds λ z + b of sin over an interval (for CROWN), sound for any
  λ, with its own stated slack.

Imports numpy and the standard library only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "TRIG_SLACK",
    "TWO_PI",
    "UNDERFLOW_SLACK",
    "UNIT_ROUNDOFF",
    "down",
    "gamma",
    "interval_affine",
    "interval_cos",
    "interval_multiply",
    "interval_sin",
    "interval_square",
    "midpoint_radius",
    "sin_relaxation",
    "up",
]

UNIT_ROUNDOFF = 2.0**-53
#: absolute widening of every sine and cosine (≥ 4 ulp of any number in [−1, 1])
TRIG_SLACK = 16 * UNIT_ROUNDOFF
#: absolute widening per summed term against underflow (far below anything else here)
UNDERFLOW_SLACK = 2.0**-1000
TWO_PI = 2 * math.pi


def gamma(n: int, unit: float = UNIT_ROUNDOFF) -> float:
    """γ_n = n u / (1 − n u): the relative error bound of an n-term dot product."""
    return n * unit / (1 - n * unit)


def down(values: np.ndarray) -> np.ndarray:
    """The next float below (covers one correctly rounded operation's error on a lower bound)."""
    return np.nextafter(values, -np.inf)


def up(values: np.ndarray) -> np.ndarray:
    """The next float above (covers one correctly rounded operation's error on an upper bound)."""
    return np.nextafter(values, np.inf)


# ----- elementary interval operations ---------------------------------------------------------
def midpoint_radius(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(c, r) with [low, high] ⊂ [c − r, c + r] in exact arithmetic."""
    centre = 0.5 * (low + high)
    radius = np.maximum(up(high - centre), up(centre - low))
    return centre, radius


def interval_affine(
    low: np.ndarray, high: np.ndarray, weight: np.ndarray, bias: np.ndarray | float = 0.0, absolute=None
) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure of {x @ weight + bias : low ≤ x ≤ high} (rows are boxes), rounded outward.

    ``absolute``: |weight|, where the caller keeps it."""
    absolute = np.abs(weight) if absolute is None else absolute
    centre, radius = midpoint_radius(low, high)
    bias = np.asarray(bias, dtype=np.float64)
    g = gamma(weight.shape[0] + 2)
    z = centre @ weight + bias
    error = g * (np.abs(centre) @ absolute + np.abs(bias))
    spread = (radius @ absolute + error) * (1 + 4 * g) + UNDERFLOW_SLACK * (weight.shape[0] + 1)
    return down(z - spread), up(z + spread)


def _trig_interval(low: np.ndarray, high: np.ndarray, function, peak: float) -> tuple[np.ndarray, np.ndarray]:
    """The range of ``function`` (sin or cos) over [low, high]; its maxima lie at peak + 2kπ, its
    minima at peak + π + 2kπ."""
    slack = 1e-12 * (1 + np.abs(low) + np.abs(high))
    at_low, at_high = function(low), function(high)
    lower, upper = np.minimum(at_low, at_high), np.maximum(at_low, at_high)
    top = peak + TWO_PI * np.floor((high + slack - peak) / TWO_PI)
    bottom = peak + math.pi + TWO_PI * np.floor((high + slack - peak - math.pi) / TWO_PI)
    start = low - slack
    np.putmask(upper, top >= start, 1.0)
    np.putmask(lower, bottom >= start, -1.0)
    lower = np.maximum(lower - TRIG_SLACK, -1.0)
    upper = np.minimum(upper + TRIG_SLACK, 1.0)
    full = (high - low) >= TWO_PI * (1 - 1e-12)
    if full.any():
        lower, upper = np.where(full, -1.0, lower), np.where(full, 1.0, upper)
    return lower, upper


def interval_sin(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure of sin over [low, high] (exact range, widened by :data:`TRIG_SLACK`)."""
    return _trig_interval(low, high, np.sin, math.pi / 2)


def interval_cos(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An enclosure of cos over [low, high]."""
    return _trig_interval(low, high, np.cos, 0.0)


def interval_multiply(a_low, a_high, b_low, b_high) -> tuple[np.ndarray, np.ndarray]:
    """[a] · [b], elementwise, rounded outward."""
    products = np.stack([a_low * b_low, a_low * b_high, a_high * b_low, a_high * b_high])
    return down(products.min(axis=0)), up(products.max(axis=0))


def interval_square(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """{x² : low ≤ x ≤ high}, rounded outward (0 where the interval holds 0)."""
    small = np.where((low <= 0) & (high >= 0), 0.0, np.minimum(low * low, high * high))
    return np.maximum(down(small), 0.0), up(np.maximum(low * low, high * high))


def sin_relaxation(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(λ, b_low, b_high) with λ z + b_low ≤ sin z ≤ λ z + b_high for every z in [low, high].

    λ is the chord's slope (cos of the midpoint for an interval below 10⁻⁶; 0 for one of 2π or
    more, with b = ∓1). Any λ gives a sound pair: b_low and b_high are the minimum and maximum of
    φ(z) = sin z − λ z over the interval, found at its ends and its critical points
    z = ±arccos λ + 2kπ. A computed critical point misses the true one by ~10⁻¹³ where φ is flat
    (an error of ~10⁻²⁶ in φ); φ's own rounding (the sine's 4 ulp, λ z's product and the
    difference) stays below 10⁻¹⁵ (1 + |z|): the slack 10⁻¹³ + 10⁻¹⁵ (|low| + |high|) covers both.
    """
    width = high - low
    full = width >= TWO_PI * (1 - 1e-12)
    small = width < 1e-6
    middle = 0.5 * (low + high)
    ends = np.empty((2, *low.shape))
    ends[0], ends[1] = low, high
    at_ends = np.sin(ends)
    chord = (at_ends[1] - at_ends[0]) / np.where(small, 1.0, width)
    slope = np.clip(np.where(small, np.cos(middle), chord), -1.0, 1.0)
    slope = np.where(full, 0.0, slope)
    angle = np.arccos(slope)
    # the critical points ±arccos λ + 2kπ nearest above low, and one period either side, clipped
    offsets = np.empty((2, *low.shape))
    offsets[0], offsets[1] = angle, -angle
    first = offsets + TWO_PI * np.ceil((low - offsets) / TWO_PI)
    inner = np.empty((3, *first.shape))
    inner[0], inner[1], inner[2] = first - TWO_PI, first, first + TWO_PI
    inner = np.minimum(np.maximum(inner, low), high)
    at_ends = at_ends - slope * ends
    at_inner = np.sin(inner) - slope * inner
    minimum = np.minimum(at_ends.min(axis=0), at_inner.min(axis=(0, 1)))
    maximum = np.maximum(at_ends.max(axis=0), at_inner.max(axis=(0, 1)))
    slack = 1e-13 + 1e-15 * (np.abs(low) + np.abs(high))
    b_low = np.where(full, -1.0, minimum - slack)
    b_high = np.where(full, 1.0, maximum + slack)
    return slope, b_low, b_high
