"""One safety convention: which side of V is safe, by how much, at which τ, for a model and an env.

Every tool that turns a value into a verdict asks :func:`safety_convention`: the filter (when to
override), the RL statistics and the evaluation (whether an episode started safe) and
``filters.assurance.verify`` (which samples the model accepts). The rules:

- the *margin* is ``sign · (V − offset)``; the safe side is ``margin > threshold``;
- ``sign`` is +1 where the tube {V ≤ 0} is unsafe (avoid problems, and an env that keeps out of
  a reach tube such as the human's FRT) and −1 where the tube is the goal (reach problems);
- ``offset`` is the env's ``safety_offset`` (e.g. a collision radius added to an FRT);
- ``threshold`` is the model's certified level where its certificate covers this use (the
  stricter of the model-adversary and the closed-loop certificate's levels), else a small
  margin, plus the env's ``reaction_margin``; an explicit threshold replaces all of it;
- V is queried at the env's ``safety_horizon`` (None: the model's horizon);
- a β change is an outside surprise where the state lies outside the tube the previous β
  predicted for now: that tube is the previous β's at the same time-to-go, or, where β holds an
  opponent's state that the model lets move (the human's position of the FRT), one env step
  longer (the env's ``predicted_tube_step``), since the previous β's tube one step on contains
  every tube the opponent's admitted step leads to.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_MARGIN = 1e-3


def default_threshold(value_function: Any, tube_is_unsafe: bool | None = None) -> float:
    """The certified level where the model has one that covers this use (as a margin), else a small margin.

    A certificate bounds the errors of the verdict the model's problem makes: "safe" for an avoid
    problem, "reachable" for a reach problem. It covers a filter that keeps out of an avoid tube
    or inside a reach tube, not one that keeps out of a reach tube (the human's FRT).
    """
    level = value_function.certified_level
    unsafe = (value_function.problem == "avoid") if tube_is_unsafe is None else tube_is_unsafe
    if level is None:
        return DEFAULT_MARGIN
    covered = (value_function.problem == "avoid" and unsafe) or (value_function.problem == "reach" and not unsafe)
    if not covered:
        return DEFAULT_MARGIN
    sign = 1.0 if unsafe else -1.0
    # a closed-loop certificate may have needed a stricter level (e.g. one that holds over whole
    # episodes, longer than the model's horizon): the filter keeps the stricter of the two
    closed_loop = getattr(value_function, "metadata", {}).get("closed_loop_certification") or {}
    closed_level = closed_loop.get("level")
    margin = sign * float(level)
    return margin if closed_level is None else max(margin, sign * float(closed_level))


@dataclass(frozen=True)
class SafetyConvention:
    """How V becomes a verdict for one (model, env) pair; see the module docstring."""

    sign: float
    threshold: float
    offset: float = 0.0
    #: time (s) added to the time-to-go of the tube the previous β predicts for now (module docstring)
    prediction_step: float = 0.0

    @property
    def tube_is_unsafe(self) -> bool:
        return self.sign > 0

    @staticmethod
    def horizon(core: Any) -> float | None:
        """The time-to-go at which the env asks for V now (None: the model's horizon)."""
        return None if core is None else getattr(core, "safety_horizon", None)

    def margins(self, values: np.ndarray) -> np.ndarray:
        """sign · (V − offset): positive on the safe side of the tube."""
        return self.sign * (np.asarray(values, dtype=np.float64) - self.offset)

    def is_safe(self, margins: np.ndarray) -> np.ndarray:
        """Whether each margin lies beyond the threshold."""
        return np.asarray(margins) > self.threshold

    def predicted_horizon(self, horizon: Any, model_horizon: float) -> Any:
        """The time-to-go of the tube the previous β predicts for now, from the env's ``horizon``
        (None: the model's): ``prediction_step`` longer, at most the model's horizon."""
        if not self.prediction_step:
            return horizon
        start = model_horizon if horizon is None else horizon
        later = np.minimum(np.asarray(start, dtype=np.float64) + self.prediction_step, model_horizon)
        return float(later) if later.ndim == 0 else later

    def query(
        self, value_function: Any, cores: Sequence[Any], params: np.ndarray | None = None, predicted: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """(V − offset, margin) at the cores' current states, one network query (β: the true one by
        default); ``predicted``: at the time-to-go of the tube a previous β ``params`` predicts for now."""
        states = np.stack([core.safety_state() for core in cores])
        if params is None:
            params = np.stack([np.asarray(core.beta, dtype=np.float64) for core in cores])
        query = value_function.with_options(**CONVENTION_QUERY)
        horizon = self.horizon(cores[0])
        if predicted:
            horizon = self.predicted_horizon(horizon, value_function.horizon)
        raw = query.value(states, params, horizon=horizon)
        return raw - self.offset, self.margins(raw)

    def vector_margins(
        self, query: Any, envs: Any, rows: np.ndarray, params: np.ndarray, predicted: bool = False
    ) -> np.ndarray:
        """The margins of a vector env's sub-envs ``rows`` at β ``params`` (the state where the env
        queries V, at its time-to-go, or with ``predicted`` that of the tube a previous β predicts);
        ``query``: the value function with :data:`CONVENTION_QUERY`."""
        horizon = envs.safety_horizon
        if isinstance(horizon, np.ndarray):
            horizon = horizon[rows]
        if predicted:
            horizon = self.predicted_horizon(horizon, query.horizon)
        raw = query.value(envs.safety_states(rows), np.asarray(params, dtype=np.float64), horizon=horizon)
        return self.margins(raw)

    def rows_entering_tube(
        self, query: Any, envs: Any, rows: np.ndarray, before: np.ndarray, plan: Any = None
    ) -> np.ndarray:
        """The sub-envs of ``rows`` whose β changed in the last step, from ``before`` (len(rows), p) to
        the env's current one, and so put their state from outside the old tube into the new one
        (:func:`entered_tube_by_beta_change`). The margin at the old β is queried only where the new
        one is inside the tube: a β that drifts every step costs one query of the changed rows.
        ``plan``: the map from β to the β a filter plans against (``SafetyFilter.planning_beta``),
        applied to both sides, so that a move of β the opponent can make by admitted inputs, which
        the plan already covers, is no outside surprise; None: β itself."""
        plan = plan or (lambda params: params)
        changed = np.flatnonzero(np.any(envs.beta[rows] != before, axis=1))
        if not changed.size:
            return changed
        new_margin = self.vector_margins(query, envs, rows[changed], plan(envs.beta[rows[changed]]))
        inside = np.flatnonzero(new_margin <= 0)
        if not inside.size:
            return inside
        moved = rows[changed[inside]]
        old_margin = self.vector_margins(query, envs, moved, plan(before[changed[inside]]), predicted=True)
        return moved[entered_tube_by_beta_change(old_margin, new_margin[inside])]


#: the query options of a verdict: β clamped to the trained range, states beyond the box extrapolated
CONVENTION_QUERY = {"clamp_beta": True, "outside_states": "extrapolate"}


def entered_tube_by_beta_change(old_margins: np.ndarray, new_margins: np.ndarray) -> np.ndarray:
    """Whether a β change put each state inside the new tube (margin ≤ 0 at the new β) while it was
    outside the tube the previous β predicted for now (margin > 0 there; :class:`SafetyConvention`'s
    ``predicted`` queries). No filter can save that: the episode is no longer *recoverable*."""
    return (np.asarray(new_margins) <= 0) & (np.asarray(old_margins) > 0)


def safety_convention(value_function: Any, core: Any = None, threshold: float | None = None) -> SafetyConvention:
    """The convention for ``value_function`` used on the env core ``core`` (None: the model alone)."""
    unsafe = None if core is None else getattr(core, "tube_is_unsafe", None)
    unsafe = (value_function.problem == "avoid") if unsafe is None else bool(unsafe)
    offset = 0.0 if core is None else float(getattr(core, "safety_offset", 0.0))
    if threshold is None:
        reaction = 0.0 if core is None else float(getattr(core, "reaction_margin", 0.0))
        threshold = default_threshold(value_function, unsafe) + reaction
    else:
        threshold = check_threshold(threshold)
    step = 0.0 if core is None else float(getattr(core, "predicted_tube_step", None) or 0.0)
    sign = 1.0 if unsafe else -1.0
    return SafetyConvention(sign=sign, threshold=float(threshold), offset=offset, prediction_step=step)


def check_threshold(threshold: Any) -> float:
    """A threshold must be a finite number: NaN would silently switch a filter off."""
    try:
        value = float(threshold)
    except (TypeError, ValueError):
        raise TypeError(f"threshold must be a number, got {threshold!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"threshold must be finite, got {threshold!r} (NaN or inf would disable the filter)")
    return value


def rollout_contradicts(sign: float, outcome: np.ndarray) -> np.ndarray:
    """Whether a rollout's min l contradicts "accepted": it enters the target (avoid, sign +1)
    or misses it (reach, sign −1)."""
    return outcome <= 0 if sign > 0 else outcome > 0
