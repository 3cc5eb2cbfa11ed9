"""The array namespace of the description's inputs, with a fast path for plain numpy arrays.

``array_api_compat.array_namespace`` inspects every argument of every call, and an env or
filter step calls it dozens of times on small numpy arrays. For numpy inputs this returns at
once a copy of ``array_api_compat.numpy`` in which the functions the system descriptions call on
every step are numpy's own, or leaner equivalents of them (``stack``, ``clip``, and
``zeros_like``/``ones_like``/``full`` without the compatibility wrapper), with the same results.
Anything else (torch, JAX, Python numbers) goes through ``array_api_compat.array_namespace``.
"""

from __future__ import annotations

import types
from typing import Any

import array_api_compat
import array_api_compat.numpy as compat_numpy
import numpy as np


def _stack(arrays: Any, axis: int = 0) -> np.ndarray:
    """``np.stack`` for the few small arrays of a system description: one ``np.array`` and a
    transposed view where the new axis is not the first."""
    try:
        stacked = np.array(arrays if isinstance(arrays, list) else list(arrays))
    except ValueError:  # arrays of different shapes: numpy's own, clearer error
        return np.stack(arrays, axis=axis)
    ndim = stacked.ndim
    position = axis + ndim if axis < 0 else axis
    if not 0 <= position < ndim:
        return np.stack(arrays, axis=axis)  # numpy's own error
    if position == 0:
        return stacked
    order = tuple(range(1, position + 1)) + (0,) + tuple(range(position + 1, ndim))
    return stacked.transpose(order)


def _clip(x: np.ndarray, /, min: Any = None, max: Any = None) -> np.ndarray:  # noqa: A002 (the array API's names)
    """The array API's ``clip`` on numpy arrays: maximum, then minimum (NaN propagates, as in numpy)."""
    if min is not None:
        x = np.maximum(x, min)
    if max is not None:
        x = np.minimum(x, max)
    return np.asarray(x)


numpy_namespace = types.SimpleNamespace(**vars(compat_numpy))
numpy_namespace.stack = _stack
numpy_namespace.clip = _clip
numpy_namespace.zeros_like = np.zeros_like
numpy_namespace.ones_like = np.ones_like
numpy_namespace.full = np.full


def array_namespace(*arrays: Any) -> Any:
    """The array-API namespace of ``arrays`` (a lean numpy one without inspection when all are ndarrays)."""
    if all(type(a) is np.ndarray for a in arrays):
        return numpy_namespace
    return array_api_compat.array_namespace(*arrays)
