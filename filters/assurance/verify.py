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
from dataclasses import asdict
from typing import Any

from filters.assurance.certificates import (
    Certificate,
    certify,
    certify_closed_loop,
    model_adversary,
    stale_closed_loop,
)
from filters.assurance.model_rollouts import accepted_but_contradicted, rollout_min_target, rollout_validation
from filters.assurance.sampling import sample_accepted, sample_domain
from filters.assurance.statistics import binomial_tail_epsilon, samples_needed
from filters.cli import add_plugin_argument, load_plugins
from filters.model.value_function import ValueFunction, load_value_function, update_metadata
from safe_envs.scenarios import scenario_names

# the validation and certification API, importable from the command's module as well
__all__ = [
    "Certificate",
    "accepted_but_contradicted",
    "binomial_tail_epsilon",
    "certify",
    "certify_closed_loop",
    "main",
    "model_adversary",
    "rollout_min_target",
    "rollout_validation",
    "sample_accepted",
    "sample_domain",
    "samples_needed",
    "stale_closed_loop",
]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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
    return parser


def _check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse out-of-range settings before any model is loaded."""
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


def _certify_closed_loop_command(parser: argparse.ArgumentParser, args: argparse.Namespace, vf: ValueFunction) -> None:
    """``--adversary falsifier``: the closed-loop certificate, printed and (``--write``) stored."""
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


def _validation_entry(args: argparse.Namespace, vf: ValueFunction) -> dict[str, Any]:
    """Rollout validation at V vs 0, printed; the ``validation`` entry of the model's JSON."""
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
    return {"rollouts": validation}


def _print_flushed(line: str) -> None:
    print(line, flush=True)


def _certification_entry(args: argparse.Namespace, vf: ValueFunction) -> dict[str, Any]:
    """``--certify``: the model-adversary certificate, printed; the ``certification`` entry of the model's JSON."""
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
    return {**asdict(certificate), "adversary": model_adversary(vf.system)}


def _write_entries(vf: ValueFunction, entries: dict[str, Any]) -> None:
    """Store the entries in the model's JSON; a closed-loop certificate made at the old δ goes."""
    stale = ()
    if "certification" in entries and stale_closed_loop(vf.metadata, entries["certification"]["level"]):
        stale = ("closed_loop_certification",)
    update_metadata(vf.directory, remove=stale, merge=("validation",), **entries)
    print(f"stored in {vf.directory}/model.json")
    if stale:
        print(
            "removed the closed-loop certificate: it was made at the previous δ; rerun "
            f"`python -m filters.assurance.verify {vf.scenario} --adversary falsifier --write`"
        )


def main(argv: list[str] | None = None) -> None:
    load_plugins(argv)  # before the parser is built: a plugin's scenarios are among its choices
    parser = _parser()
    args = parser.parse_args(argv)
    _check_arguments(parser, args)
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    if args.adversary == "falsifier":
        _certify_closed_loop_command(parser, args, vf)
        return
    entries = {"validation": _validation_entry(args, vf)}
    if args.certify:
        entries["certification"] = _certification_entry(args, vf)
    if args.write:
        _write_entries(vf, entries)


if __name__ == "__main__":
    main()
