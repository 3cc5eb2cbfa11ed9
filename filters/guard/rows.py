"""What a decision reads of the envs beyond their states and β, and the batch's time-to-go.

:class:`EnvRows` is the interface :meth:`SafetyFilter.decide <filters.guard.decision.SafetyFilter.decide>`
reads through, so that one decision serves a list of single envs (:class:`CoreRows`, here) and a
native vector env's arrays (:class:`~filters.guard.vector_wrapper.VectorEnvRows`) alike.
:func:`shared_horizon` folds the envs' time-to-go into the one argument a decision takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

__all__ = ["CoreRows", "EnvRows", "shared_horizon"]


class EnvRows(Protocol):
    """What :meth:`SafetyFilter.decide` reads of the envs beyond their states and β: their action
    space and, for the rows that get the closer look, what the method needs of those envs."""

    @property
    def action_space(self) -> gym.spaces.Box:
        """One env's action space (the core's units)."""

    @property
    def action_is_control(self) -> bool:
        """Whether an env's action is the system's control."""

    def motion_states(self, rows: np.ndarray) -> np.ndarray:
        """The agents' own states (M, d) of the envs ``rows``, for the trajectory check."""

    def actions_from_gradients(self, rows: np.ndarray, gradients: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The safe actions (M, a) of the envs ``rows`` implied by their ∇V (M, n) at β (M, p)."""


class CoreRows:
    """:class:`EnvRows` for a list of env cores (their ``unwrapped`` single envs)."""

    __slots__ = ("cores",)

    def __init__(self, cores: Sequence[Any]):
        self.cores = cores

    @property
    def action_space(self) -> gym.spaces.Box:
        return self.cores[0].action_space

    @property
    def action_is_control(self) -> bool:
        return self.cores[0].action_is_control

    def motion_states(self, rows: np.ndarray) -> np.ndarray:
        return np.stack([self.cores[i].motion_state() for i in rows])

    def actions_from_gradients(self, rows: np.ndarray, gradients: np.ndarray, params: np.ndarray) -> np.ndarray:
        cores = [self.cores[i] for i in rows]
        return np.stack([core.action_from_gradient(g, p) for core, g, p in zip(cores, gradients, params, strict=True)])


def shared_horizon(horizons: Sequence[float | None]) -> float | np.ndarray | None:
    """The time-to-go of a batch: one value where every env asks for the same (None: the model's
    horizon), else an array with one per env (envs whose deadlines fall at different times)."""
    first = horizons[0]
    if all(horizon == first for horizon in horizons):
        return first
    return np.array(horizons, dtype=np.float64)
