"""Rollout evaluation: no filter vs the nominal filter vs the adaptive filter.

    python -m filters.evaluate --scenario air3d --episodes 500 [--out results/air3d]

Every mode sees the same episodes (the same seeds: initial states and β schedules). Episodes run
in lockstep batches, and each step's filter decision for the whole batch is one network query.
Prints the table, writes ``episodes.csv``, ``summary.csv`` and ``summary.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the environments)
from filters.safety_filter import SafetyFilter
from filters.value_function import ValueFunction, load_value_function
from safe_envs.systems import wrap_angle

MODES = ("none", "nominal", "adaptive")


# ----- task policies (what the filter protects): batched over env cores -------------------
def air3d_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """The paper's task controller: head north with gain 4, clipped to the current bound."""
    from safe_envs.envs.air3d import heading_controller

    headings = np.array([core.evader[2] for core in cores])
    bounds = np.array([core.turn_bound() for core in cores])
    return np.asarray(heading_controller(headings, bounds), dtype=np.float32).reshape(-1, 1)


def rocket_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """Descend at 15 m/s with zero lateral speed, upright: gravity compensation plus PD terms.

    It does not know where the pad is; landing on it is the reach filter's job.
    """
    states = np.stack([core.state for core in cores])
    _, _, theta, y_dot, z_dot, theta_dot = states.T
    lateral_accel = -2.0 * y_dot
    vertical_accel = 9.81 + 3.0 * (-15.0 - z_dot)
    # world-frame acceleration → body-frame thrust (u1 lateral, u2 along the rod)
    u1 = np.cos(theta) * lateral_accel + np.sin(theta) * vertical_accel
    u2 = -np.sin(theta) * lateral_accel + np.cos(theta) * vertical_accel
    u1 = u1 - (20.0 * theta + 8.0 * theta_dot) / 0.3
    return np.clip(np.stack([u1, u2], axis=1), -250, 250).astype(np.float32)


def human_robot_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    from safe_envs.envs.human_robot import goal_seeking_action

    return np.concatenate([goal_seeking_action(core) for core in cores]).reshape(-1, 1)


def three_vehicle_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """Each evader turns towards its goal (gain 2, saturated)."""
    states = np.stack([core.state for core in cores])
    goals = np.stack([core.goals for core in cores])  # (N, 2, 2)
    actions = []
    for car in range(2):
        offset = goals[:, car] - states[:, 3 * car : 3 * car + 2]
        desired = np.arctan2(offset[:, 1], offset[:, 0])
        actions.append(np.clip(2.0 * wrap_angle(desired - states[:, 3 * car + 2]), -1.1, 1.1))
    return np.stack(actions, axis=1).astype(np.float32)


@dataclass
class ScenarioSpec:
    """How to evaluate one scenario."""

    env_id: str
    env_kwargs: dict[str, Any]
    policy: Callable[[list[Any], np.ndarray], np.ndarray]
    failure: str
    success: str
    needs_value_function_in_env: bool = False


SCENARIOS: dict[str, ScenarioSpec] = {
    "air3d": ScenarioSpec(
        "ParamAir3D-v0",
        {"dt": 0.005, "max_time": 2.0, "beta_schedule": "random", "pursuer": "worst_case"},
        air3d_task_policy,
        "collision",
        "goal_reached",
        needs_value_function_in_env=True,
    ),
    "rocket_landing": ScenarioSpec(
        "ParamRocketLanding-v0", {"dt": 0.01, "beta_schedule": "random"}, rocket_task_policy, "missed", "landed"
    ),
    "human_robot": ScenarioSpec("ParamHumanRobot-v0", {}, human_robot_task_policy, "collision", "goal_reached"),
    "three_vehicle": ScenarioSpec(
        "ParamThreeVehicle-v0",
        {"pursuer": "worst_case"},
        three_vehicle_task_policy,
        "collision",
        "goal_reached",
        needs_value_function_in_env=True,
    ),
}


@dataclass
class EpisodeResult:
    seed: int
    mode: str
    failure: bool = False
    success: bool = False
    steps: int = 0
    filtered_steps: int = 0
    min_distance: float = math.inf
    return_: float = 0.0
    started_safe: bool = True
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


def run_batch(
    spec: ScenarioSpec,
    vf: ValueFunction,
    mode: str,
    seeds: list[int],
    threshold: float | None,
    policy: Callable[[list[Any], np.ndarray], np.ndarray] | None = None,
) -> list[EpisodeResult]:
    """Run one batch of episodes in lockstep under one mode (``policy``: the scenario's task policy by default)."""
    policy = policy or spec.policy
    kwargs = dict(spec.env_kwargs)
    if spec.needs_value_function_in_env:
        kwargs["value_function"] = vf
    envs = [gym.make(spec.env_id, **kwargs) for _ in seeds]
    cores = [env.unwrapped for env in envs]
    safety = SafetyFilter(vf, mode="adaptive" if mode == "none" else mode, threshold=threshold)
    truth = SafetyFilter(vf, mode="adaptive", threshold=threshold)
    for configured in (safety, truth):
        configured.check_env(cores[0])
    results = [EpisodeResult(seed, mode) for seed in seeds]
    resets = [env.reset(seed=seed) for env, seed in zip(envs, seeds, strict=True)]
    observations = [obs for obs, _ in resets]
    infos = [info for _, info in resets]
    _, initial = truth.filter(cores, policy(cores, np.stack(observations)))
    for result, margin, info in zip(results, initial["margin"], infos, strict=True):
        result.started_safe = bool(margin > truth.threshold)
        result.min_distance = info.get("distance", math.inf)
    active = list(range(len(envs)))
    while active:
        live = [cores[i] for i in active]
        actions = policy(live, np.stack([observations[i] for i in active]))
        if mode != "none":
            actions, details = safety.filter(live, actions)
        if spec.needs_value_function_in_env:
            queue_worst_case_disturbances(vf, live)
        still = []
        for j, i in enumerate(active):
            observations[i], reward, terminated, truncated, info = envs[i].step(actions[j])
            result = results[i]
            result.steps += 1
            result.return_ += reward
            result.filtered_steps += int(mode != "none" and details["filter_active"][j])
            result.failure |= bool(info.get(spec.failure, False))
            result.success |= bool(info.get(spec.success, False))
            result.min_distance = min(result.min_distance, info.get("distance", math.inf))
            if not (terminated or truncated):
                still.append(i)
        active = still
    for env in envs:
        env.close()
    return results


def queue_worst_case_disturbances(vf: ValueFunction, cores: list[Any]) -> None:
    """One batched query for the worst-case opponents of all envs (each env would ask alone)."""

    pursuing = [core for core in cores if core.pursuer_mode == "worst_case"]
    if not pursuing:
        return
    states = np.stack([core.safety_state() for core in pursuing])
    params = np.stack([core.beta for core in pursuing])
    disturbances = vf.optimal_disturbance(states, params, clamp_params=True)
    for core, disturbance in zip(pursuing, disturbances, strict=True):
        core.queue_disturbance(disturbance)


def summarize(results: list[EpisodeResult]) -> dict[str, float]:
    total = len(results)
    failures = sum(r.failure for r in results)
    safe_starts = [r for r in results if r.started_safe]
    safe_failures = sum(r.failure for r in safe_starts)
    low, high = wilson_interval(failures, total)
    safe_low, safe_high = wilson_interval(safe_failures, len(safe_starts))
    return {
        "episodes": total,
        "failure_rate": failures / total,
        "failure_ci_low": low,
        "failure_ci_high": high,
        "safe_start_episodes": len(safe_starts),
        "safe_start_failure_rate": safe_failures / max(1, len(safe_starts)),
        "safe_start_ci_low": safe_low,
        "safe_start_ci_high": safe_high,
        "success_rate": sum(r.success for r in results) / total,
        "override_fraction": sum(r.filtered_steps for r in results) / max(1, sum(r.steps for r in results)),
        "mean_min_distance": float(np.mean([r.min_distance for r in results])),
        "mean_return": float(np.mean([r.return_ for r in results])),
    }


def evaluate(
    scenario: str,
    episodes: int,
    vf: ValueFunction | None = None,
    seed: int = 0,
    batch_size: int = 100,
    threshold: float | None = None,
    modes: tuple[str, ...] = MODES,
    progress: bool = True,
    policy: Callable[[list[Any], np.ndarray], np.ndarray] | None = None,
    env_overrides: dict[str, Any] | None = None,
) -> tuple[dict[str, dict[str, float]], list[EpisodeResult]]:
    """Summaries per mode and all episode results (``policy``: e.g. a trained agent's;
    ``env_overrides``: env kwargs that replace the scenario's, e.g. ``max_time``)."""
    from tqdm import tqdm

    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {sorted(SCENARIOS)}")
    spec = SCENARIOS[scenario]
    if env_overrides:
        spec = dataclasses.replace(spec, env_kwargs={**spec.env_kwargs, **env_overrides})
    vf = vf or load_value_function(scenario)
    seeds = [seed + i for i in range(episodes)]
    everything: list[EpisodeResult] = []
    summaries = {}
    with tqdm(total=episodes * len(modes), disable=not progress, desc=f"{scenario} rollouts", unit="ep") as bar:
        for mode in modes:
            results = []
            for start in range(0, episodes, batch_size):
                chunk = seeds[start : start + batch_size]
                results += run_batch(spec, vf, mode, chunk, threshold, policy)
                bar.update(len(chunk))
            summaries[mode] = summarize(results)
            everything += results
    return summaries, everything


def format_summary(scenario: str, summaries: dict[str, dict[str, float]]) -> str:
    spec = SCENARIOS[scenario]
    lines = [
        f"| filter | {spec.failure} rate (95% CI) | {spec.failure} rate, safe starts (95% CI) | task success | "
        "steps overridden | mean min distance |",
        "|---|---|---|---|---|---|",
    ]
    for mode, s in summaries.items():
        lines.append(
            f"| {mode} | {100 * s['failure_rate']:.1f} % "
            f"({100 * s['failure_ci_low']:.1f}–{100 * s['failure_ci_high']:.1f}) "
            f"| {100 * s['safe_start_failure_rate']:.1f} % ({100 * s['safe_start_ci_low']:.1f}–"
            f"{100 * s['safe_start_ci_high']:.1f}) of {s['safe_start_episodes']} "
            f"| {100 * s['success_rate']:.1f} % | {100 * s['override_fraction']:.1f} % | {s['mean_min_distance']:.3f} |"
        )
    return "\n".join(lines)


def write_outputs(out: Path, scenario: str, summaries, results: list[EpisodeResult]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with open(out / "episodes.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            ["seed", "mode", "failure", "success", "started_safe", "steps", "filtered_steps", "min_distance", "return"]
        )
        for r in results:
            writer.writerow(
                [
                    r.seed,
                    r.mode,
                    int(r.failure),
                    int(r.success),
                    int(r.started_safe),
                    r.steps,
                    r.filtered_steps,
                    f"{r.min_distance:.5f}",
                    f"{r.return_:.4f}",
                ]
            )
    with open(out / "summary.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        keys = list(next(iter(summaries.values())))
        writer.writerow(["mode", *keys])
        for mode, s in summaries.items():
            writer.writerow([mode, *(s[k] for k in keys)])
    spec = SCENARIOS[scenario]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    modes = list(summaries)
    for ax, key, title in (
        (axes[0], "failure", f"{spec.failure} rate, all starts"),
        (axes[1], "safe_start_failure", f"{spec.failure} rate, starts outside the tube"),
    ):
        rate_key = "failure_rate" if key == "failure" else "safe_start_failure_rate"
        low_key = "failure_ci_low" if key == "failure" else "safe_start_ci_low"
        high_key = "failure_ci_high" if key == "failure" else "safe_start_ci_high"
        rates = np.array([summaries[m][rate_key] for m in modes])
        errors = np.array(
            [[rates[k] - summaries[m][low_key], summaries[m][high_key] - rates[k]] for k, m in enumerate(modes)]
        ).T.clip(min=0.0)  # the Wilson bounds meet the rate at 0 % and 100 %, up to rounding
        ax.bar(modes, 100 * rates, yerr=100 * errors, capsize=6, color=["#999999", "#d62728", "#1f77b4"][: len(modes)])
        ax.set_ylabel("% of episodes")
        ax.set_title(title)
    fig.suptitle(f"{scenario}: {summaries[modes[0]]['episodes']} episodes per filter mode (95 % Wilson intervals)")
    fig.tight_layout()
    fig.savefig(out / "summary.png", dpi=100)
    plt.close(fig)


def agent_policy(path: str) -> Callable[[list[Any], np.ndarray], np.ndarray]:
    """A saved Stable-Baselines3 agent as a batched, deterministic policy."""
    import json

    from filters.train_agent import load_agent, rescale_from_unit_box

    agent = load_agent(path)
    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    summary = folder / "summary.json"
    normalized = bool(json.loads(summary.read_text()).get("normalized_actions")) if summary.exists() else False

    def act(cores: list[Any], observations: np.ndarray) -> np.ndarray:
        actions, _ = agent.predict(observations, deterministic=True)
        if normalized:  # trained in [−1, 1] (see filters.train_agent.make_env)
            return rescale_from_unit_box(actions, cores[0].action_space)
        return np.asarray(actions, dtype=np.float32)

    return act


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d", choices=sorted(SCENARIOS))
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument("--agent", default=None, help="a saved SB3 agent (zip) to evaluate instead of the task policy")
    parser.add_argument("--max-time", type=float, default=None, help="episode length (s) instead of the scenario's")
    parser.add_argument("--beta-schedule", default=None, help="the envs' beta_schedule instead of the scenario's")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    overrides: dict[str, Any] = {}
    if args.beta_schedule is not None:
        overrides["beta_schedule"] = args.beta_schedule
    if args.max_time is not None:
        if args.max_time <= 0:
            parser.error("--max-time must be positive")
        overrides["max_time"] = args.max_time
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    policy = agent_policy(args.agent) if args.agent else None
    start = time.perf_counter()
    summaries, results = evaluate(
        args.scenario,
        args.episodes,
        vf,
        args.seed,
        args.batch_size,
        args.threshold,
        policy=policy,
        env_overrides=overrides,
    )
    print(format_summary(args.scenario, summaries))
    out = Path(args.out or f"results/{args.scenario}")
    write_outputs(out, args.scenario, summaries, results)
    print(
        f"{args.episodes} episodes x {len(summaries)} modes in {time.perf_counter() - start:.0f} s; "
        f"CSV and plot in {out}/"
    )


if __name__ == "__main__":
    main()
