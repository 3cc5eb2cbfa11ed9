"""The boundary value l(x; β) and its ∇l for the numpy path, in float64.

Why: V = l + (τ / T) · s · NN, so ∂V/∂x needs ∇l beside the network's gradient, without torch's
autograd. A system that writes out its ``target_gradient`` gives it exactly; for the others, and
for every reach-avoid system (whose boundary value is max(l, g), which ``target_gradient`` does
not cover), ∇l comes from central differences, all 2n + 1 evaluations in one batched call of the
boundary value. This module imports only numpy and the standard library.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from safe_envs.systems import ControlAffineSystem

FD_RELATIVE_STEP = 1e-6
"""Central-difference step for ∇l, as a fraction of each state's range (high − low)."""


class TargetGradient:
    """l and ∇l of one system's target: its ``target_gradient`` where it has one (and no
    constraint), else :meth:`central_differences`."""

    def __init__(self, system: ControlAffineSystem):
        """Read the system's analytic ∇l, if any, and lay out the central-difference offsets once."""
        self.system = system
        self.state_dim = n = int(system.state_dim)
        self.analytic: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = (
            None if system.has_constraint else getattr(system, "target_gradient", None)
        )
        # one (2n + 1, 1, n) block of offsets: row 0 is the point itself, then +h_i e_i, then −h_i e_i
        step = FD_RELATIVE_STEP * (np.asarray(system.state_high, np.float64) - np.asarray(system.state_low, np.float64))
        offsets = np.zeros((2 * n + 1, 1, n))
        offsets[1 : n + 1, 0] = np.diag(step)
        offsets[n + 1 :, 0] = -np.diag(step)
        self._offsets = offsets
        self._inverse_width = (0.5 / step)[:, None]  # (n, 1): 1 / (2 h_i)

    def value_and_gradient(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """l (N,) and ∇l (N, n): the system's ``target_gradient`` where it had one at construction,
        else :meth:`central_differences`."""
        if self.analytic is None:
            return self.central_differences(states, params)
        gradient = np.asarray(self.analytic(states, params), dtype=np.float64)
        return self.system.terminal_value(states, params), gradient

    def central_differences(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """l (N,) and ∇l (N, n) by central differences in float64, in one batched target call.

        The point and its 2n perturbed copies (step 1e-6 of each state's range) are stacked into
        one (2n + 1, N, n) array. Truncation and rounding errors are ~1e-9 relative away from
        kinks. Within one step of a kink of l (a max/min/abs: the min over pairs of the
        three-vehicle target, the rocket's max of two pad distances, the apex of a distance cone)
        the result blends the two sides' slopes, exactly their average on the kink, where autograd
        returns the active side's (torch too averages on an exact tie of a max/min). Points that
        close to a kink are a ~1e-6 fraction of random ones.
        """
        # (2n + 1, N, n): the point, then +h_i e_i, then −h_i e_i (the same numbers either way). For
        # many states, copies plus one column each: a broadcast add of the (2n + 1, 1, n) offsets
        # runs an inner loop of n elements, ~10× slower on a 1,024-state chunk
        n = self.state_dim
        if len(states) <= 64:
            shifted = states[None] + self._offsets
        else:
            shifted = np.repeat(states[None], 2 * n + 1, axis=0)
            for i in range(n):
                shifted[1 + i, :, i] += self._offsets[1 + i, 0, i]
                shifted[1 + n + i, :, i] += self._offsets[1 + n + i, 0, i]
        # np.repeat, not broadcast_to: a real (2n + 1, N, p) array, and ~2 µs cheaper per call
        repeated = np.repeat(params[None], shifted.shape[0], axis=0)
        values = np.asarray(self.system.terminal_value(shifted, repeated), np.float64)
        gradient = (values[1 : n + 1] - values[n + 1 :]) * self._inverse_width  # (n, N)
        return values[0], gradient.T
