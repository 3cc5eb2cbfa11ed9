"""Validation by rollouts and certification of a safe level (scenario optimisation).

    python -m filters.assurance.verify air3d [--samples 100000] [--certify --epsilon 1e-3 --write]
    python -m filters.assurance.verify air3d --certify --epsilon 1e-3 --failure-probability 1e-10
    python -m filters.assurance.verify air3d --adversary falsifier --epsilon 0.01 --failure-probability 1e-3 \
        [--backend ray [--address auto]]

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
β is ``--failure-probability``, the probability that the certificate itself is wrong (that the
samples drawn happened to hide a larger unsafe share than ε); ``--confidence`` is its former name.

The rollouts run in chunks on ``--backend serial`` (this process) or ``--backend ray`` (Ray tasks
on a local cluster started for the run, or on the one at ``--address``): the same answer either
way (:mod:`filters.assurance.backend`). A scenario that a ``--plugin`` registers ships no model:
pass ``--model`` with its folder.

``--certify`` chooses δ from ``--calibration-samples`` rollouts (100,000 by default; a line says
when they are done, and each fresh round prints its count). ``--adversary falsifier`` certifies
the filtered closed loop over the scenario's episode length (its env's ``max_time``) unless
``--horizon`` names another, and says which; ``--seed`` seeds the samples and the search.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import math
from dataclasses import asdict
from typing import Any

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments
from filters.assurance.certificates import (
    Certificate,
    certify,
    certify_closed_loop,
    model_adversary,
    stale_closed_loop,
)
from filters.assurance.falsify import CHUNK_ROWS
from filters.assurance.model_rollouts import (
    ROLLOUT_CHUNK,
    accepted_but_contradicted,
    rollout_min_target,
    rollout_validation,
)
from filters.assurance.regions import REGION_NAMES, named_region
from filters.assurance.sampling import sample_accepted, sample_domain
from filters.assurance.statistics import binomial_tail_epsilon, samples_needed
from filters.cli import add_plugin_argument, load_plugins
from filters.model.file_schema import REGION_CERTIFICATES
from filters.model.value_function import ValueFunction, update_metadata
from safe_envs.scenarios import get_scenario, scenario_names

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
    parser.add_argument("--model", default=None, help=MODEL_HELP)
    parser.add_argument("--samples", type=int, default=100_000, help="rollout-validation samples")
    parser.add_argument("--dt", type=float, default=0.005)
    parser.add_argument("--certify", action="store_true")
    parser.add_argument(
        "--calibration-samples",
        type=int,
        default=100_000,
        help="with --certify: the rollouts the level δ is chosen from before the fresh test (default 100,000; "
        "fewer are faster, and a level chosen from fewer is more often raised by a failed fresh round)",
    )
    parser.add_argument("--seed", type=int, default=0, help="the samples' and the falsifier's seed (default 0)")
    parser.add_argument(
        "--region",
        choices=REGION_NAMES,
        default="box",
        help="with --certify: the input region certified: the model's whole box (default; stored under "
        "certification), or the starts the scenario's env draws at reset (env_starts; stored under "
        "region_certifications.env_starts, without the box's rollout validation)",
    )
    parser.add_argument("--epsilon", type=float, default=1e-3)
    parser.add_argument(
        "--failure-probability",
        "--confidence",
        dest="failure_probability",
        type=float,
        default=1e-10,
        metavar="BETA",
        help="β, the probability that the certificate itself is wrong (its ε does not hold): it holds with "
        "confidence 1 − β (default 1e-10; --confidence is the former name)",
    )
    parser.add_argument(
        "--allowed-violations",
        type=int,
        default=0,
        help="k: violations the fresh samples (or, with --adversary falsifier, the starts) may show for the "
        "same ε, at the price of more of them (the outlier-tolerant certificate; default 0)",
    )
    parser.add_argument(
        "--adversary",
        choices=["model", "falsifier"],
        default="model",
        help="certify against the model's own d* (rollouts of u*, d*) or, for the filtered closed loop, "
        "against the search-based falsifier (needs a stored certified level)",
    )
    parser.add_argument(
        "--horizon",
        type=float,
        default=None,
        help="with --adversary falsifier: episode length (s; default: the scenario's env's episode length, "
        "else the model's horizon T)",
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
    parser.add_argument(
        "--chunk-rows",
        type=int,
        default=None,
        help="rollouts per chunk (one task on a backend; default: 32,768 model-play rollouts, 4,096 with "
        "--adversary falsifier). The same chunks give the same answer on every backend; smaller ones "
        "spread a run over more workers",
    )
    add_backend_arguments(parser)
    return parser


def _check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse out-of-range settings before any model is loaded."""
    if args.samples < 1:
        parser.error(f"--samples must be at least 1, got {args.samples}")
    if args.calibration_samples < 1:
        parser.error(f"--calibration-samples must be at least 1, got {args.calibration_samples}")
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.1):
        parser.error(f"--dt must lie in (0, 0.1] s, got {args.dt}")
    if not (0 < args.epsilon < 1 and 0 < args.failure_probability < 1):
        parser.error("--epsilon and --failure-probability must lie in (0, 1)")
    if args.allowed_violations < 0:
        parser.error("--allowed-violations must be non-negative")
    if args.region != "box" and not args.certify:
        parser.error("--region names the region of a --certify run")
    if args.adversary != "falsifier" and (args.horizon, args.level) != (None, None):
        parser.error("--horizon and --level are options of --adversary falsifier")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        parser.error(f"--horizon must be positive, got {args.horizon}")
    if args.segments < 1:
        parser.error(f"--segments must be at least 1, got {args.segments}")
    if args.chunk_rows is not None and args.chunk_rows < 1:
        parser.error(f"--chunk-rows must be at least 1, got {args.chunk_rows}")


def _certify_closed_loop_command(
    parser: argparse.ArgumentParser, args: argparse.Namespace, vf: ValueFunction, backend: Backend
) -> None:
    """``--adversary falsifier``: the closed-loop certificate, printed and (``--write``) stored;
    over the env's episode length unless ``--horizon`` names another."""
    horizon, source = args.horizon, "--horizon"
    if horizon is None:
        horizon, source = episode_length(vf.scenario), "the env's episode length"
    if horizon is None:
        horizon, source = vf.horizon, "the model's horizon T (the env names no other episode length)"
    print(f"closed loop over {horizon:g} s: {source}", flush=True)
    try:
        closed = certify_closed_loop(
            vf,
            args.epsilon,
            args.failure_probability,
            seed=args.seed,
            horizon_s=horizon,
            dt=max(args.dt, 0.01),
            segments=args.segments,
            level=args.level,
            allowed_violations=args.allowed_violations,
            backend=backend,
            progress=True,
            chunk_rows=args.chunk_rows or CHUNK_ROWS,
        )
    except ValueError as error:
        parser.error(str(error))
    print(
        f"closed loop of {vf.scenario} against the falsifier: {closed['violations']} violations in "
        f"{closed['samples']:,} starts at level {closed['level']:+.4f} over {closed['horizon_s']:g} s; with "
        f"confidence 1 − {args.failure_probability:g}, at most ε = {closed['epsilon']:.2e} of that set fails "
        f"({closed['seconds']:.0f} s)"
    )
    if args.write:
        update_metadata(vf.directory, closed_loop_certification=closed)
        print(f"stored in {vf.directory}/model.json")


def episode_length(scenario: str) -> float | None:
    """The episode length (s) of the scenario's env as the evaluation runs it: its
    ``eval_env_kwargs``' ``max_time``, else the registered env's, else the env class's default;
    None where the scenario names no such length (the caller falls back to the model's horizon)."""
    import gymnasium as gym

    spec = get_scenario(scenario)
    length = dict(spec.eval_env_kwargs).get("max_time")
    if length is None and spec.env_id in gym.registry:
        length = gym.spec(spec.env_id).kwargs.get("max_time")
    if length is None:
        entry = spec.entry_point
        if isinstance(entry, str):
            module, _, name = entry.partition(":")
            entry = getattr(importlib.import_module(module), name)
        parameter = inspect.signature(entry).parameters.get("max_time")
        if parameter is not None and parameter.default is not inspect.Parameter.empty:
            length = parameter.default
    return None if length is None else float(length)


def _validation_entry(args: argparse.Namespace, vf: ValueFunction, backend: Backend) -> dict[str, Any]:
    """Rollout validation at V vs 0, printed; the ``validation`` entry of the model's JSON."""
    validation = rollout_validation(
        vf, args.samples, dt=args.dt, chunk=args.chunk_rows or ROLLOUT_CHUNK, backend=backend, progress=True
    )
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


def _certification_entry(args: argparse.Namespace, vf: ValueFunction, backend: Backend) -> dict[str, Any]:
    """``--certify``: the model-adversary certificate over ``--region``, printed; the entry of the
    model's JSON (``certification``, or the region's under ``region_certifications``)."""
    region = named_region(args.region, vf, args.scenario)
    print(f"certifying over the region {region.name!r}: {region.description}", flush=True)
    certificate = certify(
        vf,
        args.epsilon,
        args.failure_probability,
        args.allowed_violations,
        calibration_samples=args.calibration_samples,
        seed=args.seed,
        dt=args.dt,
        progress=_print_flushed,
        backend=backend,
        progress_bar=True,
        chunk=args.chunk_rows or ROLLOUT_CHUNK,
        region=region,
    )
    print(
        f"certified level δ = {certificate.level:.4f}: with confidence 1 − {args.failure_probability:g}, at most "
        f"ε = {certificate.epsilon:.2e} of {{V {'>' if vf.problem == 'avoid' else '<'} δ}} is unsafe "
        f"({certificate.violations} violations in {certificate.samples:,} fresh rollouts)"
    )
    share = "volume" if region.name == "box" else f"share of {region.name}"
    print(f"| learned safe {share} | certified safe {share} | violation rate on fresh samples |")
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
    merge = tuple(key for key in ("validation", REGION_CERTIFICATES) if key in entries)
    update_metadata(vf.directory, remove=stale, merge=merge, **entries)
    print(f"stored in {vf.directory}/model.json")
    if stale:
        print(
            "removed the closed-loop certificate: it was made at the previous δ; rerun "
            f"`python -m filters.assurance.verify {vf.scenario} --adversary falsifier --write`"
        )


def main(argv: list[str] | None = None) -> None:
    plugins = load_plugins(argv)  # before the parser is built: a plugin's scenarios are among its choices
    parser = _parser()
    args = parser.parse_args(argv)
    _check_arguments(parser, args)
    backend = backend_from_arguments(parser, args, plugins)
    vf = model_from_arguments(parser, args.scenario, args.model)
    with backend:
        if args.adversary == "falsifier":
            _certify_closed_loop_command(parser, args, vf, backend)
            return
        if args.certify and args.region != "box":  # a region's certificate, beside the box's
            entries = {REGION_CERTIFICATES: {args.region: _certification_entry(args, vf, backend)}}
        else:
            entries = {"validation": _validation_entry(args, vf, backend)}
            if args.certify:
                entries["certification"] = _certification_entry(args, vf, backend)
    if args.write:
        _write_entries(vf, entries)


if __name__ == "__main__":
    main()
