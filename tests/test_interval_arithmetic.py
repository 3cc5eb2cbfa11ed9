"""The interval pieces of the sound bounds (filters.model.interval_arithmetic) against sampled truth:
sine and cosine enclosures hold every sampled value and are the exact range up to their stated
widening; the sine's linear relaxation lies below and above sin at every sample."""

from __future__ import annotations

import math

import numpy as np

from filters.model.interval_arithmetic import TRIG_SLACK, interval_cos, interval_sin, sin_relaxation


def random_intervals(count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Intervals of widths from 10⁻⁹ to 10 (a few of 2π or more, some degenerate) at centres up to ±60."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-60, 60, count) * rng.choice([1.0, 0.01], count)
    width = rng.exponential(1.0, count) * rng.choice([1e-9, 1e-3, 0.1, 1.0, 10.0], count)
    width[::11] = 0.0
    return centre - width / 2, centre + width / 2


def samples(low: np.ndarray, high: np.ndarray, per: int = 257) -> np.ndarray:
    """(per, N) points of each interval, its ends included."""
    return low[None, :] + (high - low)[None, :] * np.linspace(0.0, 1.0, per)[:, None]


def test_the_sine_and_cosine_enclosures_are_the_sampled_range_widened_by_their_slack():
    low, high = random_intervals(3000, 0)
    z = samples(low, high)
    for enclosure, function in ((interval_sin, np.sin), (interval_cos, np.cos)):
        lower, upper = enclosure(low, high)
        values = function(z)
        assert np.all(lower <= values.min(axis=0)) and np.all(values.max(axis=0) <= upper)
        # narrow intervals (the samples find the extremes to within width² / 8 · 256⁻²): the range, widened
        narrow = (high - low) < 1e-3
        assert np.all(values.min(axis=0)[narrow] - lower[narrow] <= 2 * TRIG_SLACK + 1e-15)
        assert np.all(upper[narrow] - values.max(axis=0)[narrow] <= 2 * TRIG_SLACK + 1e-15)
        # an interval holding a critical point reaches ±1
        wide = (high - low) >= 2 * math.pi
        assert np.all(lower[wide] == -1.0) and np.all(upper[wide] == 1.0)


def test_the_sine_relaxation_lies_below_and_above_sin_and_touches_it():
    low, high = random_intervals(3000, 1)
    slope, b_low, b_high = sin_relaxation(low, high)
    z = samples(low, high)
    gap_low = np.sin(z) - (slope * z + b_low)
    gap_high = (slope * z + b_high) - np.sin(z)
    assert np.all(gap_low >= 0) and np.all(gap_high >= 0)
    # for intervals below 2π the bounds are the extremes of sin z − λ z: a sample comes close to each
    partial = (high - low) < 0.1
    assert np.all(gap_low.min(axis=0)[partial] < 1e-6) and np.all(gap_high.min(axis=0)[partial] < 1e-6)
