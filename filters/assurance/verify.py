"""Validation by rollouts and certification of a safe level (scenario optimisation).

    python -m filters.assurance.verify air3d [--samples 100000] [--certify --epsilon 1e-3 --confidence 1e-10 --write]

A learned value function is checked against what its own policy achieves: states and
parameters are sampled uniformly in the domain, each is rolled out for the horizon with the
true dynamics under the model's optimal control (and, for games, the model's optimal
disturbance), and the outcome is compared with the model's verdict. For an avoid problem a
*violation* is a state the model calls safe (V > level) whose rollout enters the target; for a
reach problem, a state the model calls reachable (V < level) whose rollout misses the target.

Certification (Lin & Bansal, "Generating formal safety assurances for high-dimensional
reachability"): pick the level δ above which the sampled states show no violation, then draw N
fresh states from {V > δ} ({V < δ} for reach) and count the violations k. The binomial tail
bound gives ε such that, with confidence 1 − β, at most a fraction ε of that set is unsafe:
Σ_{i ≤ k} C(N, i) ε^i (1 − ε)^(N − i) ≤ β. With k = 0, ε = 10⁻³ and β = 10⁻¹⁰ this needs
N ≥ ln β / ln(1 − ε) ≈ 23,015 samples. The outlier-tolerant variant accepts k > 0 and grows N.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from filters.assurance.falsify import falsify
from filters.cli import add_plugin_argument, load_plugins
from filters.guard.convention import rollout_contradicts, safety_convention
from filters.model.value_function import ValueFunction, load_value_function, update_metadata
from safe_envs.scenarios import scenario_names


def rollout_min_target(
    vf: ValueFunction, states: np.ndarray, params: np.ndarray, dt: float = 0.005, chunk: int = 32_768
) -> np.ndarray:
    """min over the horizon of l(x(t); β) under the model's optimal inputs, per sample (N,).

    For a reach-avoid problem the outcome is min_t max(l(x(t)), max_{s ≤ t} g(x(s))): ≤ 0 only
    where the target is reached before the constraint is ever touched (a rocket that meets the
    ground off the pad has failed, wherever it goes after). The inputs use the time-to-go left
    (τ = T − t), as the finite-horizon game prescribes.
    """
    system = vf.system
    out = np.empty(len(states))
    steps = int(round(vf.horizon / dt))
    for start in range(0, len(states), chunk):
        x = torch.as_tensor(states[start : start + chunk], dtype=torch.float32)
        beta = torch.as_tensor(params[start : start + chunk], dtype=torch.float32)
        constrained = system.has_constraint
        worst_constraint = system.constraint(x, beta) if constrained else None
        lowest = torch.maximum(system.target(x, beta), worst_constraint) if constrained else system.target(x, beta)
        for k in range(steps):
            tau = torch.full((len(x),), vf.horizon - k * dt, dtype=torch.float32)
            _, gradient = vf.value_and_gradient_tensors(system.wrap_state(x), tau, beta)
            control = system.optimal_control(x, gradient, beta)
            disturbance = system.optimal_disturbance(x, gradient, beta) if system.has_disturbance else None
            x = system.wrap_state(x + dt * system.dynamics(x, control, disturbance, beta))
            target = system.target(x, beta)
            if constrained:
                worst_constraint = torch.maximum(worst_constraint, system.constraint(x, beta))
                target = torch.maximum(target, worst_constraint)
            lowest = torch.minimum(lowest, target)
        out[start : start + chunk] = lowest.double().numpy()
    return out


def sample_domain(vf: ValueFunction, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform states and parameters in the model's trained domain."""
    system = vf.system
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.param_low, system.param_high, (count, system.param_dim))
    return states, params


def violations(vf: ValueFunction, values: np.ndarray, outcome: np.ndarray, level: float) -> np.ndarray:
    """Samples the model accepts at ``level`` (V > level for avoid, V < level for reach) whose
    rollout contradicts it (enters the target for avoid, misses it for reach)."""
    sign = safety_convention(vf).sign
    return (sign * values > sign * level) & rollout_contradicts(sign, outcome)


def rollout_validation(vf: ValueFunction, samples: int, seed: int = 0, dt: float = 0.005) -> dict[str, float]:
    """How often rollouts contradict the model's verdict (V vs 0): ``false_safe_rate`` among the
    states it accepts (safe for avoid, reachable for reach), ``false_unsafe_rate`` among the others."""
    rng = np.random.default_rng(seed)
    states, params = sample_domain(vf, samples, rng)
    values = vf.value(states, params)
    outcome = rollout_min_target(vf, states, params, dt)
    sign = safety_convention(vf).sign
    accepted = sign * values > 0
    truly_good = ~rollout_contradicts(sign, outcome)
    return {
        "samples": samples,
        "dt": dt,
        "false_safe_rate": float(np.sum(accepted & ~truly_good) / max(1, accepted.sum())),
        "false_unsafe_rate": float(np.sum(~accepted & truly_good) / max(1, (~accepted).sum())),
        "accepted_fraction": float(accepted.mean()),
    }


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


@dataclass
class Certificate:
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


def certify(
    vf: ValueFunction,
    epsilon: float = 1e-3,
    confidence: float = 1e-10,
    allowed_violations: int = 0,
    calibration_samples: int = 100_000,
    seed: int = 0,
    dt: float = 0.005,
    progress: Callable[[str], None] | None = None,
) -> Certificate:
    """Find a level δ with a probabilistic guarantee (see the module docstring).

    ``progress`` receives one line per round of fresh samples (a run can take many rounds)."""
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    sign = safety_convention(vf).sign
    states, params = sample_domain(vf, calibration_samples, rng)
    values = vf.value(states, params)
    outcome = rollout_min_target(vf, states, params, dt)
    bad = rollout_contradicts(sign, outcome)
    # δ: beyond the worst sampled contradiction (in the accepting direction), at least 0
    level = max(0.0, float(np.max(sign * values[bad]))) if bad.any() else 0.0
    learned = float(np.mean(sign * values > 0))
    needed = samples_needed(epsilon, confidence, allowed_violations)
    while True:
        fresh_states, fresh_params = _sample_accepted(vf, needed, level, rng)
        fresh_values = vf.value(fresh_states, fresh_params)
        fresh_outcome = rollout_min_target(vf, fresh_states, fresh_params, dt)
        worst = violations(vf, fresh_values, fresh_outcome, sign * level)
        count = int(np.sum(worst))
        if progress is not None:
            progress(
                f"  level {sign * level:+.4f}: {count} violations in {needed:,} fresh rollouts "
                f"({time.perf_counter() - start:.0f} s)"
            )
        if count <= allowed_violations:
            break
        level = float(np.max(sign * fresh_values[worst]))  # raise δ past the new contradictions
    return Certificate(
        level=sign * level,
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
    )


def certify_closed_loop(
    vf: ValueFunction,
    epsilon: float = 1e-2,
    confidence: float = 1e-3,
    seed: int = 0,
    horizon_s: float | None = None,
    dt: float = 0.01,
    samples: int = 16,
    iterations: int = 3,
    segments: int = 8,
    level: float | None = None,
) -> dict[str, Any]:
    """A certificate of the *filtered closed loop* against the search-based falsifier.

    Fresh states are drawn from the model's certified set {margin > δ}; from each, a random
    policy under the default safety filter faces the falsifier's worst disturbance sequence
    (CEM over piecewise-constant sequences, :func:`filters.assurance.falsify.falsify`) for one horizon. The
    violations k among N starts give ε by the same binomial tail bound as :func:`certify`: with
    confidence 1 − β, at most ε of the certified set fails against this adversary. A system without
    a disturbance (the rocket) faces an adversarial β schedule instead, restricted to moves that keep
    the state certified at the new β (``recoverable_only``): no filter answers for the others.

    ``level`` (default: the model's certified δ) is both the filter's threshold and the starts'
    level, so a stricter level can be certified for episodes longer than the model's horizon
    (``horizon_s``), where a tube that has not quite converged lets the state drift in.
    """
    if vf.certified_level is None:
        raise ValueError(
            f"{vf.scenario}: certify the model first (filters.assurance.verify --certify), the starts come from its set"
        )
    start = time.perf_counter()
    count = samples_needed(epsilon, confidence)
    sign = safety_convention(vf).sign
    level = vf.certified_level if level is None else float(level)
    if not math.isfinite(level) or sign * level < sign * vf.certified_level:
        raise ValueError(
            f"level {level!r} must be finite and no laxer than the certified level {vf.certified_level:+.4f}: "
            "the starts must lie in the certified set"
        )
    states, params = _sample_accepted(vf, count, sign * level, np.random.default_rng(seed), as_filtered=True)
    horizon_s = vf.horizon if horizon_s is None else horizon_s
    schedule = not vf.system.has_disturbance  # then the adversary is β's schedule
    result = falsify(
        vf,
        states,
        params,
        horizon_s=horizon_s,
        dt=dt,
        policy="random",
        method="cem",
        samples=samples,
        iterations=iterations,
        segments=segments,
        vary_beta=schedule,
        recoverable_only=schedule,
        filter_kwargs={"threshold": sign * level},
        seed=seed,
    )
    searched = "recoverable β schedules" if schedule else "disturbance sequences"
    return {
        "adversary": f"falsifier: CEM over {searched}, {samples} sequences x {iterations} rounds, {segments} segments",
        "policy": "random, under the default safety filter at this level",
        "level": level,
        "horizon_s": horizon_s,
        "dt": dt,
        "samples": count,
        "violations": int(result.violations),
        "epsilon": binomial_tail_epsilon(count, int(result.violations), confidence),
        "confidence": 1 - confidence,
        "worst_outcome": float(result.outcome.min() if vf.problem == "avoid" else result.outcome.max()),
        "seconds": round(time.perf_counter() - start, 1),
    }


#: rejection sampling gives up (with an error) once it has drawn this many states at an acceptance
#: rate that would need more than twice as many
MAX_REJECTION_DRAWS = 20_000_000


def _sample_accepted(vf: ValueFunction, count: int, level: float, rng: np.random.Generator, as_filtered: bool = False):
    """Uniform samples of the set the model accepts at ``level`` (rejection sampling).

    ``as_filtered``: judge each sample as a filter reads it, V at ``system.canonical_state(x)``. For
    a system with a symmetry (three vehicles) that representative can differ from the sample
    itself (a car beyond the box is projected onto it), and the network is only nearly invariant,
    so a closed loop must start from states its filter calls safe.
    """
    sign = safety_convention(vf).sign
    kept_states, kept_params, total, drawn = [], [], 0, 0
    batch = max(4 * count, 10_000)
    while total < count:
        if drawn >= MAX_REJECTION_DRAWS and total < count * drawn / MAX_REJECTION_DRAWS / 2:
            raise RuntimeError(
                f"the set the model accepts at level {sign * level:+.4f} is {total / drawn:.2e} of the box: "
                f"{count:,} samples of it would take ~{count * drawn / max(total, 1):,.0f} draws. The level sits "
                "beyond almost all of the model's values (a violation deep inside the model's set raised it there)"
            )
        states, params = sample_domain(vf, batch, rng)
        judged = vf.system.canonical_state(states) if as_filtered else states
        keep = sign * vf.value(judged, params, outside_states="extrapolate") > level
        kept_states.append(states[keep])
        kept_params.append(params[keep])
        total += int(keep.sum())
        drawn += batch
    return np.concatenate(kept_states)[:count], np.concatenate(kept_params)[:count]


def _print_flushed(line: str) -> None:
    print(line, flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    load_plugins(argv)
    parser.add_argument("scenario", choices=scenario_names())
    add_plugin_argument(parser)
    parser.add_argument("--model", default=None)
    parser.add_argument("--samples", type=int, default=100_000, help="rollout-validation samples")
    parser.add_argument("--dt", type=float, default=0.005)
    parser.add_argument("--certify", action="store_true")
    parser.add_argument("--epsilon", type=float, default=1e-3)
    parser.add_argument("--confidence", type=float, default=1e-10, help="β: the guarantee holds with 1 − β")
    parser.add_argument("--allowed-violations", type=int, default=0)
    parser.add_argument(
        "--adversary",
        choices=["model", "falsifier"],
        default="model",
        help="certify against the model's own d* (rollouts of u*, d*) or, for the filtered closed loop, "
        "against the search-based falsifier (needs a stored certified level)",
    )
    parser.add_argument(
        "--horizon", type=float, default=None, help="with --adversary falsifier: episode length (s; default: T)"
    )
    parser.add_argument(
        "--segments", type=int, default=8, help="with --adversary falsifier: pieces of the searched sequences"
    )
    parser.add_argument(
        "--level",
        type=float,
        default=None,
        help="with --adversary falsifier: the level to certify (filter threshold and starts; default: δ)",
    )
    parser.add_argument("--write", action="store_true", help="store the results in the model's JSON")
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error(f"--samples must be at least 1, got {args.samples}")
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.1):
        parser.error(f"--dt must lie in (0, 0.1] s, got {args.dt}")
    if not (0 < args.epsilon < 1 and 0 < args.confidence < 1):
        parser.error("--epsilon and --confidence must lie in (0, 1)")
    if args.allowed_violations < 0:
        parser.error("--allowed-violations must be non-negative")
    if args.adversary != "falsifier" and (args.horizon, args.level) != (None, None):
        parser.error("--horizon and --level are options of --adversary falsifier")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        parser.error(f"--horizon must be positive, got {args.horizon}")
    if args.segments < 1:
        parser.error(f"--segments must be at least 1, got {args.segments}")
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    if args.adversary == "falsifier":
        try:
            closed = certify_closed_loop(
                vf,
                args.epsilon,
                args.confidence,
                horizon_s=args.horizon,
                dt=max(args.dt, 0.01),
                segments=args.segments,
                level=args.level,
            )
        except ValueError as error:
            parser.error(str(error))
        print(
            f"closed loop of {vf.scenario} against the falsifier: {closed['violations']} violations in "
            f"{closed['samples']:,} starts at level {closed['level']:+.4f} over {closed['horizon_s']:g} s; with "
            f"confidence 1 − {args.confidence:g}, at most ε = {closed['epsilon']:.2e} of that set fails "
            f"({closed['seconds']:.0f} s)"
        )
        if args.write:
            update_metadata(vf.directory, closed_loop_certification=closed)
            print(f"stored in {vf.directory}/model.json")
        return
    validation = rollout_validation(vf, args.samples, dt=args.dt)
    print(f"rollout validation of {vf.scenario} ({args.samples:,} uniform samples, dt = {args.dt}):")
    accepted, rejected = ("safe", "unsafe") if vf.problem == "avoid" else ("reachable", "unreachable")
    print(
        f"  called {accepted} but contradicted by the rollout: {100 * validation['false_safe_rate']:.2f} % "
        f"of the called-{accepted}"
    )
    print(
        f"  called {rejected} but contradicted by the rollout: {100 * validation['false_unsafe_rate']:.2f} % "
        f"of the called-{rejected}"
    )
    entries = {"validation": {"rollouts": validation}}
    if args.certify:
        certificate = certify(
            vf, args.epsilon, args.confidence, args.allowed_violations, dt=args.dt, progress=_print_flushed
        )
        print(
            f"certified level δ = {certificate.level:.4f}: with confidence 1 − {args.confidence:g}, at most "
            f"ε = {certificate.epsilon:.2e} of {{V {'>' if vf.problem == 'avoid' else '<'} δ}} is unsafe "
            f"({certificate.violations} violations in {certificate.samples:,} fresh rollouts)"
        )
        print("| learned safe volume | certified safe volume | violation rate on fresh samples |")
        print("|---|---|---|")
        print(
            f"| {100 * certificate.learned_safe_fraction:.2f} % | {100 * certificate.certified_safe_fraction:.2f} % "
            f"| {100 * certificate.fresh_violation_rate:.3f} % |"
        )
        entries["certification"] = {**asdict(certificate), "adversary": model_adversary(vf.system)}
    stale = ()
    if args.certify and stale_closed_loop(vf.metadata, entries["certification"]["level"]):
        stale = ("closed_loop_certification",)
    if args.write:
        update_metadata(vf.directory, remove=stale, merge=("validation",), **entries)
        print(f"stored in {vf.directory}/model.json")
        if stale:
            print(
                "removed the closed-loop certificate: it was made at the previous δ; rerun "
                f"`python -m filters.assurance.verify {vf.scenario} --adversary falsifier --write`"
            )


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


if __name__ == "__main__":
    main()
