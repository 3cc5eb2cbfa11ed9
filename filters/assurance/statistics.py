"""Episode records and their statistics: failure rates with 95 % Wilson intervals."""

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
    #: no β change put the state inside the new tube (it was outside the old one, and inside the new)
    recoverable: bool = True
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


def summarize(results: list[EpisodeResult]) -> dict[str, float]:
    """Failure and success rates (all starts, and starts the model calls safe), overrides, clearance."""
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
        "override_fraction": sum(r.filtered_steps for r in results) / max(1, sum(r.steps for r in results)),
        "mean_min_clearance": float(np.mean([r.min_clearance for r in results])),
        "mean_return": float(np.mean([r.return_ for r in results])),
    }
