"""Array versions of scalar operations the single envs do on Python floats, equal bit for bit.

A single env computes parts of its step on Python floats or one small vector (for speed), where
numpy's array function of the same name can round differently. The vector envs call these
instead, so that their episodes stay those of the single envs:

- :func:`wrap_angle_as_float`: ``wrap_angle`` of a Python float takes ``math.fmod`` twice; on an
  array it takes ``np.remainder`` once, which can differ in the last bit.
- :func:`vector_norms`: ``np.linalg.norm`` of one vector is a BLAS dot product (fused
  multiply-adds); ``np.linalg.norm(..., axis=-1)`` is not, ``np.vecdot`` is.
- :func:`uniform_draws`: ``Generator.uniform(low, high)`` is ``low + (high − low) · random()``;
  one ``random()`` per generator, the arithmetic on arrays.

Python's ``math.atan2`` and ``math.hypot`` have no such twin: numpy's versions differ from them by
at most one ulp, and the vector envs use numpy's (see :mod:`safe_envs.vector.base`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def wrap_angle_as_float(angle: np.ndarray) -> np.ndarray:
    """``safe_envs.systems.wrap_angle`` of each entry as a Python float: fmod into [−π, π)."""
    return np.fmod(np.fmod(angle + math.pi, 2 * math.pi) + 2 * math.pi, 2 * math.pi) - math.pi


def vector_norms(vectors: np.ndarray) -> np.ndarray:
    """``np.linalg.norm`` of each row, as it is computed for one vector: sqrt of its dot product."""
    return np.sqrt(np.vecdot(vectors, vectors))


def uniform_draws(generators: Sequence[np.random.Generator], low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """One ``generators[j].uniform(low[j], high[j])`` per row j, shape (M,) + the bounds' row shape.

    Each generator draws what its own ``uniform`` call would (one double per entry), so that
    every sub-env's random stream stays that of its single env.
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if low.ndim == 1:
        unit = np.array([generator.random() for generator in generators], dtype=np.float64)
    else:
        width = int(np.prod(low.shape[1:], dtype=np.int64))
        unit = np.array([generator.random(width) for generator in generators], dtype=np.float64)
    return low + (high - low) * unit.reshape(low.shape)
