"""The array namespace of the description's inputs, with a fast path for plain numpy arrays.

``array_api_compat.array_namespace`` inspects every argument (≈ 8 µs a call); an env or filter
step calls it dozens of times on small numpy arrays. For numpy inputs this returns the same
namespace (``array_api_compat.numpy``) at once; anything else (torch, JAX, Python numbers)
goes through array_api_compat as before.
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import array_api_compat.numpy as numpy_namespace
import numpy as np


def array_namespace(*arrays: Any) -> Any:
    """The array-API namespace of ``arrays`` (numpy's without inspection when all are ndarrays)."""
    if all(type(a) is np.ndarray for a in arrays):
        return numpy_namespace
    return array_api_compat.array_namespace(*arrays)
