"""The outcome of a closed-loop rollout: the lowest l along it, with the constraint carried along.

For an avoid or reach problem the outcome is min over time of l(x(t); β(t)). For a reach-avoid
problem (a constraint g) it is min_t max(l(x(t)), max_{s ≤ t} g(x(s))): ≤ 0 only where the
target is reached before the constraint is ever touched (a rocket that meets the ground off the
pad has failed, wherever it goes after). Failure is an outcome ≤ 0 for avoid problems (the
unsafe set was entered) and > 0 for reach problems (the goal was missed).

Both rollout engines fold their states in through :class:`ClosedLoopOutcome`: the model-play
rollouts of the certificates on torch tensors, and the falsifier's engine on numpy arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["ClosedLoopOutcome"]


class ClosedLoopOutcome:
    """The running outcome of a batch of rollouts, one state of each at a time.

    Call :meth:`observe` with the states (B, n) and β (B, p) at t = 0 and after every step;
    :attr:`lowest` (B,) is then the outcome so far. Tensors stay tensors (in their dtype); numpy
    inputs are read as float64.
    """

    def __init__(self, system: Any):
        self.system = system
        #: the outcome so far (B,); None before the first :meth:`observe`
        self.lowest: Any = None
        self._worst_constraint: Any = None

    def observe(self, states: Any, params: Any) -> Any:
        """Fold in the states at one time; returns l there with the worst constraint so far carried in (B,)."""
        system = self.system
        if isinstance(states, torch.Tensor):
            maximum, minimum, read = torch.maximum, torch.minimum, _as_is
        else:
            maximum, minimum, read = np.maximum, np.minimum, _as_float64
        target = read(system.target(states, params))
        if system.has_constraint:
            constraint = read(system.constraint(states, params))
            worst = self._worst_constraint
            self._worst_constraint = constraint if worst is None else maximum(worst, constraint)
            target = maximum(target, self._worst_constraint)
        self.lowest = target if self.lowest is None else minimum(self.lowest, target)
        return target


def _as_is(values: Any) -> Any:
    return values


def _as_float64(values: Any) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)
