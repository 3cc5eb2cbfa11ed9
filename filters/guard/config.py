"""The safety filter's settings in one frozen object, shared by :class:`~filters.guard.safety_filter.SafetyFilter`
and every wrapper built on it (the single-env wrapper today, a vector wrapper alike)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import numpy as np

from filters.guard.convention import check_threshold

__all__ = ["FilterConfig"]

Mode = Literal["adaptive", "nominal"]
Smoothing = Literal["none", "blend", "cbf"]
Method = Literal["gradient", "lookahead", "trajectory"]


@dataclasses.dataclass(frozen=True)
class FilterConfig:
    """How the filter decides. Every field is checked at construction, with an error that names it.

    - ``mode``: ``"adaptive"`` queries V at the env's current β, ``"nominal"`` at a fixed β.
    - ``threshold``: the margin below which the filter overrides the policy; ``None`` takes the
      model's certified level where it has one (:func:`filters.guard.convention.default_threshold`).
    - ``nominal_beta``: the fixed β of the nominal mode; ``None`` takes the env's nominal β. Its range
      is checked against the model when the filter is built.
    - ``smoothing``: ``"none"``, ``"blend"`` (mix policy and safe action over ``blend_width`` of margin)
      or ``"cbf"`` (project onto ṁ ≥ −``cbf_rate`` (m − threshold)).
    - ``method``: ``"lookahead"`` (one-step minimax on V), ``"trajectory"`` (the agent's own predicted
      path against the time-indexed tube, :mod:`filters.guard.trajectory`), ``"gradient"`` (u*(∇V) at
      the threshold), or ``None``: the trajectory check where the env declares its agent's motion
      model, else the look-ahead where the env's action is the system's control, else the gradient.
    - ``lookahead_time``: the look-ahead's step (s).
    - ``hold_replacement``: the look-ahead replaces a failing policy action by the candidate whose
      hold over up to 8 steps scores best (:mod:`filters.guard.lookahead_holds`; the default, robust
      to V's small errors near the boundary), or, with False, by its one-step score alone (the rule
      before issue #46).
    - ``opponent_steps``: over how many env steps the filter plans against the β the opponent can
      move by its own admitted inputs (the human's headings move the robot's belief; the system's
      ``beta_within_reach_of_opponent``); ``None``: the steps of the decision's horizon (the
      trajectory check's H, the look-ahead's step); 0: plan at the current β alone. The identity for
      systems whose β only the outside world changes.
    """

    mode: Mode = "adaptive"
    threshold: float | None = None
    nominal_beta: tuple[float, ...] | None = None
    smoothing: Smoothing = "none"
    blend_width: float = 0.05
    cbf_rate: float = 5.0
    method: Method | None = None
    lookahead_time: float = 0.05
    hold_replacement: bool = True
    opponent_steps: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("adaptive", "nominal"):
            raise ValueError(f"mode must be 'adaptive' or 'nominal', got {self.mode!r}")
        if self.smoothing not in ("none", "blend", "cbf"):
            raise ValueError(f"smoothing must be 'none', 'blend' or 'cbf', got {self.smoothing!r}")
        if not (math.isfinite(float(self.blend_width)) and self.blend_width > 0):
            raise ValueError(f"blend_width must be positive and finite, got {self.blend_width!r}")
        if not (math.isfinite(float(self.cbf_rate)) and self.cbf_rate >= 0):
            raise ValueError(f"cbf_rate must be non-negative and finite, got {self.cbf_rate!r}")
        if self.method not in (None, "gradient", "lookahead", "trajectory"):
            raise ValueError(
                f"method must be 'gradient', 'lookahead', 'trajectory' or None (choose by the env), got {self.method!r}"
            )
        if self.method == "lookahead" and self.smoothing != "none":
            raise ValueError("method='lookahead' chooses among candidate inputs itself: use smoothing='none'")
        if not (math.isfinite(float(self.lookahead_time)) and self.lookahead_time > 0):
            raise ValueError(f"lookahead_time must be positive and finite, got {self.lookahead_time!r}")
        if not isinstance(self.hold_replacement, (bool, np.bool_)):
            raise ValueError(f"hold_replacement must be True or False, got {self.hold_replacement!r}")
        steps = self.opponent_steps
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0):
            raise ValueError(f"opponent_steps must be None or an integer >= 0, got {steps!r}")
        # stored in plain, hashable types: the object is frozen and compares by value
        object.__setattr__(self, "blend_width", float(self.blend_width))
        object.__setattr__(self, "cbf_rate", float(self.cbf_rate))
        object.__setattr__(self, "lookahead_time", float(self.lookahead_time))
        if self.threshold is not None:
            object.__setattr__(self, "threshold", check_threshold(self.threshold))
        if self.nominal_beta is not None:
            try:
                beta = tuple(np.asarray(self.nominal_beta, dtype=np.float64).reshape(-1).tolist())
            except (TypeError, ValueError):
                raise ValueError(f"nominal_beta must be a sequence of numbers, got {self.nominal_beta!r}") from None
            object.__setattr__(self, "nominal_beta", beta)

    @classmethod
    def build(cls, config: FilterConfig | None = None, **options: Any) -> FilterConfig:
        """``config`` with ``options`` replacing its fields (the defaults where ``config`` is None);
        an unknown option is a TypeError that names it and lists the known ones."""
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(
                f"unknown filter option(s) {', '.join(unknown)}; the options are {', '.join(sorted(known))}"
            )
        if config is not None and not isinstance(config, cls):
            raise TypeError(f"config must be a FilterConfig, got {config!r}")
        return dataclasses.replace(config, **options) if config is not None else cls(**options)
