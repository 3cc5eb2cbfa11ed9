"""Certificates of a safe level (scenario optimisation): against the model's own play, and of the
filtered closed loop against the falsifier.

Model-adversary certificate (Lin & Bansal, "Generating formal safety assurances for
high-dimensional reachability"): pick a level δ from calibration samples
(:func:`calibrated_level`), then draw N fresh states from {V > δ} ({V < δ} for reach) and count the
violations k (:mod:`filters.assurance.model_rollouts`). The binomial tail bound
(:func:`filters.assurance.statistics.binomial_tail_epsilon`) gives ε such that, with confidence
1 − β, at most a fraction ε of that set is unsafe. With k = 0, ε = 10⁻³ and β = 10⁻¹⁰ this needs
N ≥ ln β / ln(1 − ε) ≈ 23,015 samples, and δ must lie past the worst sampled contradiction. The
outlier-tolerant variant (Lin & Bansal, "Verification of neural reachable tubes via scenario
optimization and conformal prediction") accepts k > 0 and grows N for the same ε and β: δ can then
sit where contradictions are rarer than ε instead of past the single worst one.

Closed-loop certificate: the same bound over starts of the certified set from which a random
policy under the default filter faces the falsifier (:func:`filters.assurance.falsify.falsify`).

Both draw their samples in the driver and run the rollouts on a backend
(:mod:`filters.assurance.backend`: this process, or Ray tasks); the violations are counted over the
chunks' results put back in order, so N and k are the sums over the workers' chunks, and ε is
computed once, here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from filters.assurance.backend import Backend, using_backend
from filters.assurance.falsification_result import FalsificationResult
from filters.assurance.falsify import CHUNK_ROWS, falsify
from filters.assurance.model_rollouts import ROLLOUT_CHUNK, accepted_but_contradicted, rollout_min_target
from filters.assurance.regions import InputRegion, box_region
from filters.assurance.sampling import sample_accepted
from filters.assurance.search import SearchSettings, search_settings
from filters.assurance.statistics import binomial_tail_epsilon, samples_needed, wilson_interval
from filters.guard.convention import rollout_contradicts
from filters.model.value_function import ValueFunction
from safe_envs.deprecation import renamed_keywords

__all__ = [
    "Certificate",
    "calibrated_level",
    "certify",
    "certify_closed_loop",
    "closed_loop_level",
    "falsify_certified_starts",
    "model_adversary",
    "stale_closed_loop",
]


@dataclass
class Certificate:
    """A model-adversary certificate, as stored under ``certification`` in the model's JSON."""

    level: float
    epsilon: float
    confidence: float
    samples: int
    violations: int
    allowed_violations: int
    learned_safe_fraction: float
    certified_safe_fraction: float
    fresh_violation_rate: float
    dt: float
    seconds: float
    #: the region the samples were drawn from (:meth:`InputRegion.record`): the whole box by default
    region: dict[str, str] | None = None
    #: the calibration rollouts δ was chosen from (None: a certificate stored before they were recorded)
    calibration_samples: int | None = None


@renamed_keywords(vf="value_function")
def certify(
    value_function: ValueFunction,
    epsilon: float = 1e-3,
    confidence: float = 1e-10,
    allowed_violations: int = 0,
    calibration_samples: int = 100_000,
    seed: int = 0,
    dt: float = 0.005,
    progress: Callable[[str], None] | None = None,
    *,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress_bar: bool = False,
    chunk: int = ROLLOUT_CHUNK,
    region: InputRegion | None = None,
) -> Certificate:
    """Find a level δ with a probabilistic guarantee (see the module docstring).

    ``progress`` receives one line per round of fresh samples (a run can take many rounds);
    ``progress_bar``: a bar over each batch of rollouts. ``backend`` (with ``address``): where the
    rollouts run in chunks of ``chunk`` samples, see :mod:`filters.assurance.backend`. ``region``:
    the input region the calibration and fresh samples come from (:mod:`filters.assurance.regions`;
    the model's whole box by default): the guarantee holds for the accepted part of that region,
    and ``certified_safe_fraction`` is the share of the region the level accepts."""
    region = box_region(value_function) if region is None else region
    with using_backend(backend, address) as runner:
        rollouts = _Rollouts(runner, chunk, progress_bar)
        return _certify(
            value_function,
            epsilon,
            confidence,
            allowed_violations,
            calibration_samples,
            seed,
            dt,
            progress,
            rollouts,
            region,
        )


@dataclass(frozen=True)
class _Rollouts:
    """Where and how the certificate's model-play rollouts run."""

    backend: Backend
    chunk: int
    progress: bool

    def outcomes(self, vf: ValueFunction, states: np.ndarray, params: np.ndarray, dt: float) -> np.ndarray:
        return rollout_min_target(vf, states, params, dt, self.chunk, backend=self.backend, progress=self.progress)


def _certify(
    vf: ValueFunction,
    epsilon: float,
    confidence: float,
    allowed_violations: int,
    calibration_samples: int,
    seed: int,
    dt: float,
    progress: Callable[[str], None] | None,
    rollouts: _Rollouts,
    region: InputRegion | None = None,
) -> Certificate:
    start = time.perf_counter()
    region = box_region(vf) if region is None else region
    rng = np.random.default_rng(seed)
    sign = vf.tube_sign
    states, params = region.sample(calibration_samples, rng)
    values = vf.value(states, params)
    outcome = rollouts.outcomes(vf, states, params, dt)
    needed = samples_needed(epsilon, confidence, allowed_violations)
    # the pool the level is chosen from: the calibration samples, then every failed round's
    pool_values, pool_bad = sign * values, rollout_contradicts(sign, outcome)
    level = calibrated_level(pool_values, pool_bad, allowed_violations, needed)
    learned = float(np.mean(sign * values > 0))
    if progress is not None:
        progress(
            f"  calibration: {calibration_samples:,} rollouts, {int(np.sum(pool_bad))} contradicted, level "
            f"{sign * level:+.4f} ({time.perf_counter() - start:.0f} s)"
        )
    while True:
        fresh_states, fresh_params = sample_accepted(vf, needed, level, rng, region=region)
        fresh_values = vf.value(fresh_states, fresh_params)
        fresh_outcome = rollouts.outcomes(vf, fresh_states, fresh_params, dt)
        violating = accepted_but_contradicted(vf, fresh_values, fresh_outcome, sign * level)
        count = int(np.sum(violating))
        if progress is not None:
            progress(
                f"  level {sign * level:+.4f}: {count} violations in {needed:,} fresh rollouts "
                f"({time.perf_counter() - start:.0f} s)"
            )
        if count <= allowed_violations:
            break
        # raise δ: the level rule over the pool with this round's samples, at least past its lowest
        # contradiction (so each failed round moves δ up); the next round draws new samples
        pool_values = np.concatenate([pool_values, sign * fresh_values])
        pool_bad = np.concatenate([pool_bad, violating])
        raised = float(np.min(sign * fresh_values[violating]))
        level = max(raised, calibrated_level(pool_values, pool_bad, allowed_violations, needed))
    return Certificate(
        level=sign * level + 0.0,  # + 0.0: a level at zero is stored as 0.0, not −0.0
        epsilon=binomial_tail_epsilon(needed, count, confidence),
        confidence=1 - confidence,
        samples=needed,
        violations=count,
        allowed_violations=allowed_violations,
        learned_safe_fraction=learned,
        certified_safe_fraction=float(np.mean(sign * values > level)),
        fresh_violation_rate=count / needed,
        dt=dt,
        seconds=round(time.perf_counter() - start, 1),
        region=region.record(),
        calibration_samples=calibration_samples,
    )


def calibrated_level(
    values: np.ndarray, contradicted: np.ndarray, allowed_violations: int, fresh_samples: int
) -> float:
    """The level δ ≥ 0 the fresh test is run at, chosen from calibration samples: their values in
    the accepting direction (sign · V) and whether each one's rollout contradicted it.

    With no violations allowed, δ lies at the worst contradiction, so that the fresh test can
    pass at all. With k > 0 allowed (Lin & Bansal's outlier-tolerant scenario verification), δ is
    the smallest level at which the contradictions the fresh test should meet stay within k: the
    95 % Wilson upper bound p⁺ of the calibration's contradiction rate among {sign · V > δ},
    times N fresh samples, plus two standard deviations, ≤ k. The rule only picks where to test;
    the guarantee comes from the fresh samples alone, whatever the rule.
    """
    values = np.asarray(values, dtype=np.float64)
    contradicted = np.asarray(contradicted, dtype=bool)
    if values.shape != contradicted.shape or values.ndim != 1:
        raise ValueError(f"values {values.shape} and contradicted {contradicted.shape} must be matching 1-D arrays")
    if allowed_violations < 0:
        raise ValueError(f"allowed_violations must be non-negative, got {allowed_violations}")
    if not contradicted.any():
        return 0.0
    if allowed_violations == 0:
        return max(0.0, float(np.max(values[contradicted])))
    # candidate levels: 0 and each contradiction's value; {V > δ} then excludes that contradiction
    candidates = np.unique(np.concatenate([[0.0], values[contradicted][values[contradicted] > 0]]))
    ordered = np.sort(values)
    accepted = len(values) - np.searchsorted(ordered, candidates, side="right")
    bad_ordered = np.sort(values[contradicted])
    violations = len(bad_ordered) - np.searchsorted(bad_ordered, candidates, side="right")
    upper = np.array([wilson_interval(int(c), int(m))[1] for c, m in zip(violations, accepted, strict=True)])
    expected = fresh_samples * upper
    fits = expected + 2 * np.sqrt(expected) <= allowed_violations
    return float(candidates[np.argmax(fits)]) if fits.any() else float(candidates[-1])


@renamed_keywords(vf="value_function")
def certify_closed_loop(
    value_function: ValueFunction,
    epsilon: float = 1e-2,
    confidence: float = 1e-3,
    seed: int = 0,
    horizon_s: float | None = None,
    dt: float = 0.01,
    samples: int = 16,
    rounds: int = 3,
    segments: int = 8,
    level: float | None = None,
    *,
    allowed_violations: int = 0,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
    chunk_rows: int = CHUNK_ROWS,
    **search: Any,
) -> dict[str, Any]:
    """A certificate of the *filtered closed loop* against the search-based falsifier.

    Fresh states are drawn from the model's certified set {margin > δ}; from each, a random
    policy under the default safety filter faces the falsifier's worst disturbance sequence
    (CEM over piecewise-constant sequences, :func:`filters.assurance.falsify.falsify`, with
    ``SearchSettings(samples, rounds, segments, seed=seed)`` and the other fields ``search`` names,
    :class:`~filters.assurance.search.SearchSettings`; ``iterations``: the deprecated name of
    ``rounds``) for one horizon. The violations k among N starts give ε by the same binomial tail
    bound as :func:`certify`: with confidence 1 − β, at most ε of the certified set fails against
    this adversary. A system without a disturbance (the rocket) faces an adversarial β schedule
    instead, restricted to moves that keep the state certified at the new β
    (``certified_moves_only``): no filter answers for the others.

    ``level`` (default: the model's certified δ) is both the filter's threshold and the starts'
    level, so a stricter level can be certified for episodes longer than the model's horizon
    (``horizon_s``), where a tube that has not quite converged lets the state drift in.
    ``allowed_violations`` k: draw as many starts as k violations need for the same ε
    (``samples_needed``); ε is then the bound of the violations found, whether or not they exceed k.

    ``backend`` (with ``address``), ``chunk_rows``, ``progress``: the falsifier's; the answer is the same on each.
    """
    settings = _falsifier_settings(samples, rounds, segments, seed, search)
    level = closed_loop_level(value_function, level, allowed_violations)
    start = time.perf_counter()
    count = samples_needed(epsilon, confidence, allowed_violations)
    horizon_s = value_function.horizon if horizon_s is None else horizon_s
    result = falsify_certified_starts(
        value_function,
        count,
        level,
        settings,
        horizon_s=horizon_s,
        dt=dt,
        chunk_rows=chunk_rows,
        backend=backend,
        address=address,
        progress=progress,
    )
    schedule = not value_function.system.has_disturbance  # the adversary was β's schedule
    violations = int(result.violations)  # k, summed over the chunks' starts (N = count of them)
    return {
        "adversary": _closed_loop_adversary(settings, schedule),
        "policy": "random, under the default safety filter at this level",
        "level": level,
        "horizon_s": horizon_s,
        "dt": dt,
        "samples": count,
        "violations": violations,
        "allowed_violations": allowed_violations,
        "epsilon": binomial_tail_epsilon(count, violations, confidence),
        "confidence": 1 - confidence,
        "worst_outcome": float(result.outcome.min() if value_function.problem == "avoid" else result.outcome.max()),
        "seconds": round(time.perf_counter() - start, 1),
    }


def falsify_certified_starts(
    value_function: ValueFunction,
    count: int,
    level: float,
    settings: SearchSettings,
    *,
    horizon_s: float,
    dt: float,
    **falsifier: Any,
) -> FalsificationResult:
    """The closed-loop certificate's search: ``count`` starts drawn from {sign · V > sign · level}
    (generator ``settings.seed``, as the filter reads them), each flown by a random policy under the
    default filter at ``level`` against the falsifier's worst β schedule (of certified moves) or
    disturbance sequence for ``horizon_s``. ``falsifier``: the backend's arguments of
    :func:`~filters.assurance.falsify.falsify` (``chunk_rows``, ``backend``, ``address``, ``progress``)."""
    sign = value_function.tube_sign
    rng = np.random.default_rng(settings.seed)
    states, params = sample_accepted(value_function, count, sign * level, rng, as_filtered=True)
    schedule = not value_function.system.has_disturbance  # then the adversary is β's schedule
    return falsify(
        value_function,
        states,
        params,
        settings,
        horizon_s=horizon_s,
        dt=dt,
        policy="random",
        method="cem",
        vary_beta=schedule,
        certified_moves_only=schedule,
        filter_kwargs={"threshold": sign * level},
        **falsifier,
    )


def closed_loop_level(vf: ValueFunction, level: float | None, allowed_violations: int = 0) -> float:
    """The level a closed-loop certificate speaks about (default: the certified δ), no laxer than δ."""
    if vf.certified_level is None:
        raise ValueError(
            f"{vf.scenario}: certify the model first (filters.assurance.verify --certify), the starts come from its set"
        )
    if allowed_violations < 0:
        raise ValueError(f"allowed_violations must be non-negative, got {allowed_violations}")
    sign = vf.tube_sign
    level = vf.certified_level if level is None else float(level)
    if not math.isfinite(level) or sign * level < sign * vf.certified_level:
        raise ValueError(
            f"level {level!r} must be finite and no laxer than the certified level {vf.certified_level:+.4f}: "
            "the starts must lie in the certified set"
        )
    return level


def _closed_loop_adversary(settings: SearchSettings, schedule: bool) -> str:
    """The closed-loop certificate's adversary, in words (stored with it)."""
    searched = "β schedules of certified moves" if schedule else "disturbance sequences"
    shape = f"{settings.samples} sequences x {settings.rounds} rounds, {settings.segments} segments"
    return f"falsifier: CEM over {searched}, {shape}"


def _falsifier_settings(samples: int, rounds: int, segments: int, seed: int, search: dict[str, Any]) -> SearchSettings:
    """The closed-loop certificate's search; ``iterations`` in ``search`` (deprecated) stands for
    ``rounds`` where that was left at its default."""
    given = {"samples": samples, "segments": segments, "seed": seed, **search}
    if "iterations" not in search or rounds != SearchSettings.rounds:
        given["rounds"] = rounds
    return search_settings(None, given, "certify_closed_loop", stacklevel=5)  # under renamed_keywords


def model_adversary(system: Any) -> str:
    """How the model-adversary certificate's rollouts play, in words (stored with it)."""
    if system.has_disturbance:
        return "the model's own d* (rollouts of u*, d*)"
    return "none: the system has no disturbance (rollouts of u*)"


def stale_closed_loop(metadata: dict[str, Any], new_level: float) -> bool:
    """Whether a stored closed-loop certificate was made at the model certificate's level (its
    default) and that level is about to change: it would then speak about a set no filter uses."""
    closed = metadata.get("closed_loop_certification")
    old_level = metadata.get("certification", {}).get("level")
    if not closed or old_level is None:
        return False
    return math.isclose(closed["level"], old_level, abs_tol=1e-9) and not math.isclose(
        new_level, old_level, abs_tol=1e-9
    )
