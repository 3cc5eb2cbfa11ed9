"""The opponents of N sub-envs, each move computed for all of them at once.

A batched opponent is a callable ``(vector_env, rows) → raw disturbances (M, k)`` for the sub-envs
``rows``; the vector env saturates them with the system's disturbance set, as the single env does.
:func:`batched_opponent` picks it for the single env's opponent:

- :class:`safe_envs.opponents.ValueFunctionOpponent` → :class:`WorstCaseOpponents`: one value
  function query for every sub-env inside the trained box, the batched fallback for the others;
- a class the scenario has a batched rule for (its pure-pursuit and random pursuers) → that rule;
- any other :class:`~safe_envs.opponents.Opponent` → :class:`PerEnvOpponent`, which plays it on
  the single env, one sub-env at a time (correct, not fast).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from safe_envs.opponents import Opponent, ValueFunctionOpponent, in_trained_box

#: (vector env, sub-env indices (M,)) → raw disturbances (M, k); it may also have ``capture(env)``,
#: called after each sub-env's reset
BatchedOpponent = Callable[[Any, np.ndarray], np.ndarray]


class WorstCaseOpponents:
    """d*(x; β) at the true β for all sub-envs in one query; ``fallback`` outside the trained box."""

    def __init__(self, opponent: ValueFunctionOpponent, fallback: BatchedOpponent):
        self.value_function = opponent.value_function
        self.query = opponent.value_function.with_options(clamp_beta=True)
        # every row in one query, those beyond the box extrapolated and then replaced by the
        # fallback: the batch a filter has just checked, so the network can reuse that pass
        self.query_every_row = opponent.value_function.with_options(clamp_beta=True, outside_states="extrapolate")
        self.horizon = opponent.horizon
        self.fallback = fallback

    def capture(self, env: int) -> None:
        """Pass a sub-env's reset on to the fallback (which may keep a state of its own)."""
        capture = getattr(self.fallback, "capture", None)
        if capture is not None:
            capture(env)

    def __call__(self, vector_env: Any, rows: np.ndarray) -> np.ndarray:
        system = vector_env.system
        states = vector_env.safety_states(rows)
        inside = in_trained_box(system, states)
        moves = np.empty((len(rows), system.disturbance_dim))
        if np.all(inside):
            moves[:] = self.query.optimal_disturbance(states, vector_env.beta[rows], self.horizon)
            return moves
        if np.any(inside):
            moves[:] = self.query_every_row.optimal_disturbance(states, vector_env.beta[rows], self.horizon)
        moves[~inside] = self.fallback(vector_env, rows[~inside])
        return moves


class PerEnvOpponent:
    """Any opponent, played on the single env loaded with each sub-env's state in turn.

    Each sub-env plays its own copy of the opponent, taken right after the opponent's ``reset``
    for that sub-env's episode, so that an opponent with a state of its own plays every episode as
    the single env's would.
    """

    def __init__(self, opponent: Opponent):
        self.opponent = opponent
        self.copies: dict[int, Opponent] = {}

    def capture(self, env: int) -> None:
        """Keep the opponent as sub-env ``env``'s reset has left it."""
        self.copies[env] = copy.deepcopy(self.opponent)

    def __call__(self, vector_env: Any, rows: np.ndarray) -> np.ndarray:
        moves = []
        for env in rows:
            single = vector_env.load_single_env(int(env))
            opponent = self.copies.get(int(env), self.opponent)
            moves.append(np.asarray(opponent.act(single), dtype=np.float64).reshape(-1))
            vector_env.capture_single_env(int(env))  # an opponent may change the env (a held turn rate)
        return np.array(moves).reshape(len(rows), vector_env.system.disturbance_dim)


def batched_opponent(opponent: Opponent | None, rules: Mapping[type, BatchedOpponent]) -> BatchedOpponent | None:
    """The batched form of a single env's opponent (None for an env without one)."""
    if opponent is None:
        return None
    if isinstance(opponent, ValueFunctionOpponent):
        return WorstCaseOpponents(opponent, batched_opponent(opponent.fallback, rules))
    rule = rules.get(type(opponent))
    return rule if rule is not None else PerEnvOpponent(opponent)
