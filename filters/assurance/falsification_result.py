"""What a falsification run found: the worst outcome per start, the inputs behind it, the violation rate."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from filters.assurance.statistics import wilson_interval

__all__ = ["FalsificationResult"]


@dataclass
class FalsificationResult:
    """The worst outcome found per start, the sequences that produced it, and the violation rate.

    ``outcome`` is the closed-loop outcome (:mod:`filters.assurance.outcome`); ``failed`` whether it
    contradicts the model's verdict (≤ 0 for avoid, > 0 for reach). ``disturbances`` (N, steps,
    k) and, with ``vary_beta``, ``betas`` (N, steps, p) are the realised per-step inputs of the worst rollout:
    :func:`filters.assurance.simulator.rollout` with them (and the same policy and seed) replays it.
    ``worst_by_round`` (rounds, N) is the worst outcome found up to each round.
    """

    scenario: str
    problem: str
    method: str
    filtered: bool
    starts: np.ndarray
    params: np.ndarray
    start_margin: np.ndarray
    threshold: float | None
    outcome: np.ndarray
    failed: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray | None
    worst_is_model_adversary: np.ndarray
    model_adversary_outcome: np.ndarray | None
    worst_by_round: np.ndarray
    rollouts: int
    horizon_s: float
    dt: float
    segments: int
    seconds: float

    @property
    def count(self) -> int:
        return len(self.outcome)

    @property
    def accepted(self) -> np.ndarray:
        """Whether the filter (or, unfiltered, the model at V vs 0) called each start safe."""
        return self.start_margin > (0.0 if self.threshold is None else self.threshold)

    @property
    def violations(self) -> int:
        return int(np.sum(self.failed))

    @property
    def rate(self) -> float:
        return self.violations / max(1, self.count)

    @property
    def ci(self) -> tuple[float, float]:
        """95 % Wilson interval of the violation rate."""
        return wilson_interval(self.violations, self.count)

    def summary(self) -> dict[str, Any]:
        """The headline numbers, JSON-ready."""
        low, high = self.ci
        return {
            "scenario": self.scenario,
            "method": self.method,
            "filtered": self.filtered,
            "starts": self.count,
            "violations": self.violations,
            "rate": self.rate,
            "ci_low": low,
            "ci_high": high,
            "rollouts": self.rollouts,
            "worst_outcome": float(np.min(self.outcome)) if self.problem == "avoid" else float(np.max(self.outcome)),
            "seconds": self.seconds,
        }
