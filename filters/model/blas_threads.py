"""Holding numpy's OpenBLAS at one thread while a value-function query runs.

OpenBLAS splits a matmul over its threads once M·N·K > 2^18, so from N ≈ 32 states on a query of
the numpy network would run on several threads, and a core kept busy by another process makes
such a query ~2× slower. Each query therefore holds OpenBLAS at one thread and restores the
previous count after it (:class:`BlasThreadLimit`); where numpy uses another BLAS this is a no-op.

Imports numpy and the standard library only: the numpy query path never touches torch.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import threading
from collections.abc import Callable

import numpy as np

__all__ = ["BlasThreadLimit", "numpy_blas_limit"]


class BlasThreadLimit:
    """Context manager that holds numpy's OpenBLAS at one thread while any query is inside it.

    OpenBLAS's thread count is process-wide, so this is re-entrant and thread-safe: the first
    query to enter saves the count and sets 1, the last to leave restores it (a concurrent big
    numpy matmul in another thread runs single-threaded meanwhile). ~1 µs per query.
    """

    def __init__(self, get_threads: Callable[[], int], set_threads: Callable[[int], None]):
        self._get, self._set = get_threads, set_threads
        self._lock = threading.Lock()
        self._depth, self._saved = 0, 1
        os.register_at_fork(after_in_child=self._reset)  # a lock held by another thread at fork stays held

    def _reset(self) -> None:
        self._lock, self._depth = threading.Lock(), 0

    def __enter__(self) -> None:
        with self._lock:
            if self._depth == 0:
                self._saved = self._get()
                if self._saved != 1:
                    self._set(1)
            self._depth += 1

    def __exit__(self, *exc_info: object) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0 and self._saved != 1:
                self._set(self._saved)


def _numpy_openblas_limit() -> BlasThreadLimit | None:
    """The thread limit for the OpenBLAS that numpy's wheel bundles (or one mapped into this process)."""
    root = os.path.dirname(np.__file__)
    paths = glob.glob(os.path.join(root, os.pardir, "numpy.libs", "*openblas*")) + glob.glob(
        os.path.join(root, ".dylibs", "*openblas*")
    )
    if not paths and os.path.exists("/proc/self/maps"):
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.rsplit("/", 1)[-1].lower()})
    for path in paths:
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("64_", "_64", ""):
                getter = getattr(library, f"{prefix}_get_num_threads{suffix}", None)
                setter = getattr(library, f"{prefix}_set_num_threads{suffix}", None)
                if getter is None or setter is None:
                    continue
                getter.argtypes, getter.restype = [], ctypes.c_int
                setter.argtypes, setter.restype = [ctypes.c_int], None
                if getter() >= 1:
                    return BlasThreadLimit(getter, setter)
    return None


_BLAS_LIMIT: BlasThreadLimit | None = None
_BLAS_SEARCHED = False


def numpy_blas_limit() -> contextlib.AbstractContextManager:
    """The shared :class:`BlasThreadLimit` for numpy's BLAS, or a no-op where it is not OpenBLAS."""
    global _BLAS_LIMIT, _BLAS_SEARCHED
    if not _BLAS_SEARCHED:
        _BLAS_LIMIT, _BLAS_SEARCHED = _numpy_openblas_limit(), True
    return contextlib.nullcontext() if _BLAS_LIMIT is None else _BLAS_LIMIT
