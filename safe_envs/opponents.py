"""Opponents: the policies that play an env's disturbance (a pursuer), behind one small protocol.

An env is given its opponent (or builds one from a name). The protocol is two methods:
``reset(env, rng)`` at the start of an episode and ``act(env)`` → the raw disturbance (k,) for
the env's current state, which the env then saturates with the system's disturbance set.

:class:`ValueFunctionOpponent` plays the worst case a value function implies, d*(x; β) at the
true β. It takes any object with the value-function query API (``optimal_disturbance``), so
the simulator never imports the learner. Batched rollouts ask for all envs at once with
:func:`plan_opponents`: one network query instead of one per env.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


def in_trained_box(system: Any, states: np.ndarray) -> np.ndarray:
    """Whether each state (N, n) lies in the system's state box (periodic coordinates always do), (N,)."""
    linear = [i for i in range(system.state_dim) if i not in system.periodic_dims]
    center = 0.5 * (system.state_low[linear] + system.state_high[linear])
    return np.all(
        np.abs(states[:, linear] - center) <= 0.5 * (system.state_high[linear] - system.state_low[linear]), axis=1
    )


@runtime_checkable
class Opponent(Protocol):
    """What an env needs of the player of its disturbance."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        """Start of an episode (draw any randomness from ``rng``, the env's ``np_random``)."""

    def act(self, env: Any) -> np.ndarray:
        """The raw disturbance (k,) at the env's current state; the env saturates it."""


class ValueFunctionOpponent:
    """Worst-case opponent: d*(x; β) from a value function's gradient at the env's true β.

    Outside the value function's state box (a non-periodic coordinate beyond its bounds), where
    its gradient means nothing, it hands over to ``fallback``.
    """

    def __init__(self, value_function: Any, fallback: Opponent, horizon: float | None = None):
        if not (hasattr(value_function, "optimal_disturbance") and hasattr(value_function, "with_options")):
            raise TypeError(
                "value_function must offer with_options and optimal_disturbance (a filters.ValueFunction), "
                f"got {value_function!r}"
            )
        self.value_function = value_function
        self._query = value_function.with_options(clamp_beta=True)  # β clamped to the trained range
        self.fallback = fallback
        self.horizon = horizon
        self._queued: np.ndarray | None = None

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        self._queued = None
        self.fallback.reset(env, rng)

    def in_domain(self, env: Any) -> bool:
        """Whether the env's state lies in the value function's trained box."""
        return bool(in_trained_box(env.system, env.safety_state()[None])[0])

    def queue(self, disturbance: np.ndarray) -> None:
        """Hand over the next d*, computed outside in one batch for many envs (used once)."""
        self._queued = np.asarray(disturbance, dtype=np.float64).reshape(-1)

    def act(self, env: Any) -> np.ndarray:
        queued, self._queued = self._queued, None
        if not self.in_domain(env):
            return self.fallback.act(env)
        if queued is not None:
            return queued
        state, params = env.safety_state()[None], np.asarray(env.beta, dtype=np.float64)[None]
        return self._query.optimal_disturbance(state, params, self.horizon)[0]


def plan_opponents(cores: Sequence[Any]) -> None:
    """Compute the next move of every value-function opponent among ``cores`` in one query per model."""
    groups: dict[tuple[int, float | None], list[Any]] = {}
    for core in cores:
        opponent = getattr(core, "opponent", None)
        if isinstance(opponent, ValueFunctionOpponent) and opponent.in_domain(core):
            groups.setdefault((id(opponent.value_function), opponent.horizon), []).append(core)
    for members in groups.values():
        first = members[0].opponent
        states = np.stack([core.safety_state() for core in members])
        params = np.stack([np.asarray(core.beta, dtype=np.float64) for core in members])
        moves = first._query.optimal_disturbance(states, params, first.horizon)
        for core, move in zip(members, moves, strict=True):
            core.opponent.queue(move)
