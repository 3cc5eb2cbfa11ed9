"""The look-ahead's choice of a replacement: each candidate scored by holding it, not by one step.

When the policy's action fails the one-step test, the look-ahead
(:meth:`SafetyFilter.decide <filters.guard.decision.SafetyFilter.decide>`) applies the candidate
control with the best score. One step of h = 0.05 s moves the state so little that a learned V's
small errors near the boundary can order the candidates wrongly: near a wall the true V is flat
in the speed, a spurious bump of a few thousandths decides, and the filter hovers while a gust
pushes it in (issue #46, ``docs/examples/gusty_cart.py``).

So each candidate (u, d) pair is also held for 2, 4 and 8 look-ahead steps along the system's own
dynamics (Euler steps of h), and a candidate control's score is the lowest margin the filter
would see on those held paths (the one step's successor among them), worst over the disturbance
candidates, held as well. Held for 0.4 s, coasting drifts into the wall and braking keeps clear:
the held paths move the state by more than the model's error, where one step cannot. The rule is
the same for every scenario and reads nothing but the model (its V and horizon, which caps the
holds). The policy's own action is still accepted by the one-step test alone: the holds only
choose among replacements, so they let no more policy actions through. They choose only where no
candidate keeps the one-step margin (the filter's best effort, where the cart crept in); where one
does, the one-step choice stands, as before. A filter that keeps inside its tube (a reach
problem) keeps the one-step choice (:func:`held_scores`). A held path's point beyond a face the
system declares unsafe beyond scores below the threshold, as a one-step successor there does
(:func:`~filters.guard.lookahead_terms.beyond_declared_faces`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from filters.guard.lookahead_terms import beyond_declared_faces

__all__ = ["HOLD_STEPS", "held_scores"]

#: the held paths' points beyond the one-step look-ahead, in look-ahead steps (0.1, 0.2, 0.4 s at h = 0.05 s)
HOLD_STEPS = (2, 4, 8)


def held_scores(
    decision: Any,
    states: np.ndarray,
    params: np.ndarray,
    controls: np.ndarray,
    disturbances: np.ndarray | None,
    horizon: float | np.ndarray | None,
    one_step: np.ndarray,
) -> np.ndarray:
    """Each candidate control's score (n, K): where no candidate keeps the one-step margin (its
    worst over ``one_step`` (n, K, J) at most the threshold), the lowest margin on its held paths
    (the one step's and those after each of :data:`HOLD_STEPS`), worst over the held
    disturbances; elsewhere its one-step score.

    ``decision``: the :class:`~filters.guard.decision.SafetyFilter` (its system, value function,
    convention, look-ahead step and ``config.hold_replacement``: False scores one step alone); the
    holds capped at the model's horizon. A filter that keeps *inside* its tube (a reach problem,
    the rocket) scores one step alone: its filter overrides on most steps anyway, and held paths
    raised that further (93.9 to 98.3 % of the rocket's steps) with no episode saved."""
    steps = [s for s in HOLD_STEPS if s * decision.lookahead_time <= decision.value_function.horizon + 1e-9]
    scores = one_step.min(axis=2)
    if not steps or not decision.config.hold_replacement or decision.convention.sign < 0:
        return scores
    # the rows where no candidate keeps the one-step margin: there the filter's best effort is what
    # carries the state back, and one step's choice is what let the cart creep in; where one does,
    # its one-step choice stands (held paths there moved three vehicles' overrides up by 3 points)
    rows = np.flatnonzero(scores.max(axis=1) <= decision.threshold)
    if not rows.size:
        return scores
    sub_horizon = horizon[rows] if isinstance(horizon, np.ndarray) else horizon
    sub_disturbances = None if disturbances is None else disturbances[rows]
    held = _held_path_scores(decision, steps, states[rows], params[rows], controls[rows], sub_disturbances, sub_horizon)
    scores = scores.copy()
    scores[rows] = np.minimum(scores[rows], held)
    return scores


def _held_path_scores(decision, steps, states, params, controls, disturbances, horizon) -> np.ndarray:
    """The lowest margin on each candidate's held paths after :data:`HOLD_STEPS` (n, K), worst
    over the held disturbances."""
    system, h, vf = decision.system, decision.lookahead_time, decision.value_function
    n, k = controls.shape[:2]
    j = 1 if disturbances is None else disturbances.shape[1]
    pairs = k * j
    # every (row, u, d) as one row of the held path: states, β, u and d repeated
    state = np.repeat(states, pairs, axis=0)
    beta = np.repeat(np.minimum(np.maximum(params, system.beta_low), system.beta_high), pairs, axis=0)
    control = np.repeat(controls, j, axis=1).reshape(-1, controls.shape[2])
    disturbance = None
    if disturbances is not None:
        disturbance = np.tile(disturbances, (1, k, 1)).reshape(-1, disturbances.shape[2])
    ends = []
    for step in range(1, max(steps) + 1):
        state = system.wrap_state(state + h * np.asarray(system.dynamics(state, control, disturbance, beta)))
        if step in steps:
            ends.append(state)
    times = [s * h for s in steps]
    points = np.concatenate(ends)
    values = _path_values(vf, points, np.tile(beta, (len(steps), 1)), horizon, times, pairs)
    # a held path beyond a face the system declares unsafe beyond scores below the threshold
    margins = beyond_declared_faces(system, decision.threshold, points, decision.convention.margins(values))
    return margins.reshape(len(steps), n, k, j).min(axis=(0, 3))


def _path_values(
    vf: Any, points: np.ndarray, beta: np.ndarray, horizon: float | np.ndarray | None, times: list[float], pairs: int
) -> np.ndarray:
    """V at the held paths' points, one query: a receding filter (horizon None) asks for the
    model's horizon; a deadline counts down by each point's time."""
    if horizon is None:
        return vf.trusted_value(points, vf.check_horizon(None), beta)
    rows = len(points) // (len(times) * pairs)
    to_go = np.broadcast_to(np.asarray(horizon, dtype=np.float64), (rows,))
    left = np.stack([np.maximum(to_go - time, 0.0) for time in times])  # (holds, rows)
    later = np.repeat(left, pairs, axis=1).reshape(-1)
    return vf.trusted_value(points, vf.check_horizon(later, len(later)), beta)
