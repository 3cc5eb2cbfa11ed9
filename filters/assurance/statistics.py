"""Episode records and the binomial statistics of the assurance tools.

Failure rates of evaluation episodes with 95 % Wilson intervals, and the binomial tail bound of
the scenario-optimisation certificates (:mod:`filters.assurance.certificates`): with k
violations among N fresh samples, ε such that Σ_{i ≤ k} C(N, i) ε^i (1 − ε)^(N − i) ≤ β.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class EpisodeResult:
    """What one evaluation episode gave; ``min_clearance`` is the smallest ``info["clearance"]``."""

    seed: int
    mode: str
    failure: bool = False
    success: bool = False
    steps: int = 0
    filtered_steps: int = 0
    min_clearance: float = math.inf
    return_: float = 0.0
    started_safe: bool = True
    #: whether the episode is *recoverable*: no β change put the state inside the new tube from
    #: outside the old one (:func:`filters.guard.convention.entered_tube_by_beta_change`)
    recoverable: bool = True
    #: whether the agent left the workspace (``info["out_of_bounds"]``, where the env reports it):
    #: an outcome of its own, neither a failure nor a success
    out_of_bounds: bool = False
    #: the steps on which the filter had no option it could call safe (``info["no_safe_action"]``)
    no_safe_steps: int = 0
    extra: dict[str, float] = field(default_factory=dict)


def wilson_interval(failures: int, total: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate."""
    if total == 0:
        return (0.0, 1.0)
    rate = failures / total
    denominator = 1 + z**2 / total
    center = (rate + z**2 / (2 * total)) / denominator
    half = z * math.sqrt(rate * (1 - rate) / total + z**2 / (4 * total**2)) / denominator
    return (max(0.0, center - half), min(1.0, center + half))


def binomial_tail_epsilon(samples: int, violations: int, confidence: float) -> float:
    """Smallest ε with P[Binomial(N, ε) ≤ k] ≤ β: the guaranteed violation rate."""
    from scipy.stats import binom

    low, high = 0.0, 1.0
    for _ in range(100):
        middle = (low + high) / 2
        if binom.cdf(violations, samples, middle) > confidence:
            low = middle
        else:
            high = middle
    return high


def samples_needed(epsilon: float, confidence: float, violations: int = 0) -> int:
    """Smallest N for which k violations still certify ε at confidence 1 − β."""
    from scipy.stats import binom

    n = max(1, int(math.ceil(math.log(confidence) / math.log1p(-epsilon))))
    while binom.cdf(violations, n, epsilon) > confidence:
        n = int(n * 1.05) + 1
    return n


def _override_fraction(results: list[EpisodeResult]) -> float:
    """The share of the episodes' steps on which the filter changed the policy's action (0 for none)."""
    return sum(r.filtered_steps for r in results) / max(1, sum(r.steps for r in results))


def _out_of_bounds_and_no_safe_option(results: list[EpisodeResult]) -> dict[str, float]:
    """Leaving the workspace (rate and interval), and the filter's steps without a safe option:
    the share of episodes with at least one, and of all steps."""
    total = len(results)
    left = sum(r.out_of_bounds for r in results)
    low, high = wilson_interval(left, total)
    return {
        "out_of_bounds_rate": left / total,
        "out_of_bounds_ci_low": low,
        "out_of_bounds_ci_high": high,
        "no_safe_action_episode_rate": sum(r.no_safe_steps > 0 for r in results) / total,
        "no_safe_action_step_fraction": sum(r.no_safe_steps for r in results) / max(1, sum(r.steps for r in results)),
    }


def summarize(results: list[EpisodeResult]) -> dict[str, float]:
    """Failure and success rates (all starts, and starts the model calls safe), leaving the
    workspace, overrides (all starts, and safe starts: from inside the tube a filter overrides on
    most steps), the filter's steps without a safe option, clearance."""
    if not results:
        raise ValueError("no episode results to summarise")
    total = len(results)
    failures = sum(r.failure for r in results)
    safe_starts = [r for r in results if r.started_safe]
    safe_failures = sum(r.failure for r in safe_starts)
    low, high = wilson_interval(failures, total)
    safe_low, safe_high = wilson_interval(safe_failures, len(safe_starts))
    # what a filter can save: safe starts whose every β change left the state outside the new tube
    savable = [r for r in safe_starts if r.recoverable]
    savable_failures = sum(r.failure for r in savable)
    savable_low, savable_high = wilson_interval(savable_failures, len(savable))
    lost = [r for r in results if not (r.started_safe and r.recoverable)]
    return {
        "episodes": total,
        "failure_rate": failures / total,
        "failure_ci_low": low,
        "failure_ci_high": high,
        "safe_start_episodes": len(safe_starts),
        "safe_start_failure_rate": safe_failures / max(1, len(safe_starts)),
        "safe_start_ci_low": safe_low,
        "safe_start_ci_high": safe_high,
        "recoverable_episodes": len(savable),
        "recoverable_failure_rate": savable_failures / max(1, len(savable)),
        "recoverable_ci_low": savable_low,
        "recoverable_ci_high": savable_high,
        "unrecoverable_episodes": len(lost),
        "unrecoverable_failure_rate": sum(r.failure for r in lost) / max(1, len(lost)),
        "success_rate": sum(r.success for r in results) / total,
        **_out_of_bounds_and_no_safe_option(results),
        "override_fraction": _override_fraction(results),
        # where a filter can let go: from a start outside the tube
        "safe_start_override_fraction": _override_fraction(safe_starts),
        "mean_min_clearance": float(np.mean([r.min_clearance for r in results])),
        "mean_return": float(np.mean([r.return_ for r in results])),
    }
