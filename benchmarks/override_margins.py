"""Where the filter overrides: the share of steps, and of overrides, by the margin at which they happen.

    python benchmarks/override_margins.py [--scenario three_vehicle] [--envs 500] [--steps 400] [--seed 5]

A native vector env of ``--envs`` sub-envs (the rollout evaluation's settings: the scenario's
default opponent and β schedules, autoresets included) runs ``--steps`` steps of the scenario's
task policy under ``SafetyFilterVectorWrapper`` (adaptive, default method and threshold). Every
live step's margin (``info["margin"]``) and override flag (``info["filter_active"]``) are binned by
the margin's distance above the threshold, in quarters of the method's band (the margin below
which the look-ahead, or the trajectory check, looks closer: ``SafetyFilter.closer_look_below``).
It prints, per bin, the
share of all steps, how often the filter overrides there, and that bin's share of all overrides:
the overrides at or below the threshold are those where no action keeps the margin (the state is
in the tube as the filter sees it), the ones just above it the boundary's chattering.
"""

from __future__ import annotations

import argparse

import numpy as np

import safe_envs
from filters import SafetyFilterVectorWrapper, load_value_function
from safe_envs.vector.task_policies import batched_task_policy


def margins_and_overrides(
    scenario: str, envs: int, steps: int, seed: int
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(margins, override flags) of every live step, the threshold and the method's band."""
    spec = safe_envs.get_scenario(scenario)
    vf = load_value_function(scenario)
    wrapped = SafetyFilterVectorWrapper(spec.make_vector_env(envs, vf), vf, mode="adaptive")
    policy = batched_task_policy(spec.task_policy)
    if policy is None:
        raise SystemExit(f"scenario {scenario!r} has no batched task policy")
    base, rows = wrapped.base_env, np.arange(envs)
    observations, _ = wrapped.reset(seed=seed)
    margins, overrides = [], []
    for _ in range(steps):
        actions = np.asarray(policy(base, rows, observations), dtype=np.float32)
        observations, _, _, _, info = wrapped.step(actions)
        live = info["_margin"]  # a row reset by this step applied no action
        margins.append(info["margin"][live])
        overrides.append(info["filter_active"][live])
    return np.concatenate(margins), np.concatenate(overrides), wrapped.safety_filter.threshold, _band(wrapped)


def _band(wrapped: SafetyFilterVectorWrapper) -> float:
    """The margin above the threshold within which the filter's method looks closer
    (``SafetyFilter.closer_look_below``); a method without such a band (the plain gradient method,
    the CBF projection) is refused: it gives nothing to bin the margins by."""
    safety_filter = wrapped.safety_filter
    band = safety_filter.closer_look_below() - safety_filter.threshold
    if not 0 < band < np.inf:
        raise SystemExit(f"the {safety_filter.method} method has no band above its threshold to bin the margins by")
    return band


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="three_vehicle", choices=safe_envs.scenario_names())
    parser.add_argument("--envs", type=int, default=500)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    margins, overrides, threshold, band = margins_and_overrides(args.scenario, args.envs, args.steps, args.seed)
    edges = [-np.inf, threshold, threshold + band / 4, threshold + band / 2, threshold + band, np.inf]
    print(
        f"{args.scenario}: {len(margins):,} steps, {100 * overrides.mean():.1f} % overridden; "
        f"threshold {threshold:+.4f}, the method's band {band:.4f}\n"
    )
    print("| margin | share of steps | overridden there | share of all overrides |")
    print("|---|---|---|---|")
    for low, high in zip(edges[:-1], edges[1:], strict=True):
        inside = (margins > low) & (margins <= high)
        label = (
            f"≤ {high:+.3f}"
            if low == -np.inf
            else (f"> {low:+.3f}" if high == np.inf else f"{low:+.3f} to {high:+.3f}")
        )
        shown = 100 * overrides[inside].mean() if inside.any() else 0.0
        print(
            f"| {label} | {100 * inside.mean():.1f} % | {shown:.1f} % | "
            f"{100 * (overrides & inside).sum() / max(1, overrides.sum()):.1f} % |"
        )


if __name__ == "__main__":
    main()
