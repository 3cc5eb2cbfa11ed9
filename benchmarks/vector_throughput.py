"""Env-steps per second of the native vector envs, unfiltered and under the filter, for every scenario, in one run.

    python benchmarks/vector_throughput.py [--sizes 1 64 1024 8192] [--filtered-sizes 1 64 1024 8192]
        [--seconds 2] [--budget 60] [--scenarios air3d ...] [--actions random task]

Each scenario runs with the rollout evaluation's settings (``ScenarioSpec.env_kwargs``) and its
shipped value function where its opponent plays the worst case (Air3D, three vehicles: one
batched query per step for all N sub-envs), autoresets included, under each workload of ``--actions``:
``random`` (uniformly random actions: many states near the tube, where the filter works hardest)
and ``task`` (the scenario's task policy in its batched form, the evaluation's protected agent).
Those two run once more with the pure-pursuit opponent, without the network: what the env itself
costs. For reference the same run times one single env (``gym.make``), the way N single envs step
today.

Unfiltered: no safety filter wraps the envs.

Filtered: the same vector env (the first variant) in ``SafetyFilterVectorWrapper`` with the
adaptive filter and the scenario's default method, under the same actions. A size whose
measurement would take longer than ``--budget`` seconds (from the time of one step) is skipped.
At N = 1,024 the run also times the filter's decision alone (no env step) and reports its rate in
states/s as a share of the batched value+gradient rate on 65,536 random states, measured as
``benchmarks/filter_cost.py`` measures it (the fastest of interleaved rounds), and the filtered
env-steps/s as a ratio to the batched value-only rate.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs
from benchmarks.filter_cost import best_seconds
from filters import SafetyFilterVectorWrapper, ValueFunction, load_value_function
from safe_envs.vector.task_policies import batched_task_policy

SIZES = (1, 64, 1024, 8192)
#: the size at which the filter's decision alone is timed against the batched network rates
DECISION_SIZE = 1024


def steps_per_second(
    env: gym.Env | gym.vector.VectorEnv,
    num_envs: int,
    seconds: float,
    seed: int = 0,
    budget: float = np.inf,
    actions_from: str = "random",
    spec: safe_envs.ScenarioSpec | None = None,
) -> float:
    """Env-steps/s (sub-env steps, autoresets included) of ``env`` under ``actions_from`` ("random"
    or "task": the scenario's task policy); NaN where five steps would take longer than ``budget``
    seconds (judged from the first warm-up step)."""
    observation, _ = env.reset(seed=seed)
    space = env.action_space
    rng = np.random.default_rng(seed)
    drawn = rng.uniform(space.low, space.high, (8, *space.shape)).astype(np.float32)
    vector = isinstance(env, gym.vector.VectorEnv)
    if actions_from == "task":
        if vector:
            base, rows = env.unwrapped, np.arange(num_envs)
            batched = batched_task_policy(spec.task_policy)
            if batched is None:
                raise ValueError(f"scenario {spec.name!r} has no batched task policy")
            next_action = lambda step, obs: batched(base, rows, obs)  # noqa: E731
        else:
            core = env.unwrapped
            next_action = lambda step, obs: np.asarray(spec.task_policy([core], obs[None]), np.float32)[0]  # noqa: E731
    else:
        next_action = lambda step, obs: drawn[step % len(drawn)]  # noqa: E731
    for step in range(2):  # warm-up
        start = time.perf_counter()
        result = env.step(next_action(step, observation))
        observation = result[0]
        if 5 * (time.perf_counter() - start) > budget:
            return float("nan")
        if not vector and (result[2] or result[3]):
            observation, _ = env.reset()
    steps, start = 0, time.perf_counter()
    while True:
        result = env.step(next_action(steps, observation))
        observation = result[0]
        steps += 1
        if not vector and (result[2] or result[3]):
            observation, _ = env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 3:
            return num_envs * steps / elapsed


def decisions_per_second(
    envs: SafetyFilterVectorWrapper,
    rounds: int = 5,
    seed: int = 0,
    actions_from: str = "random",
    spec: safe_envs.ScenarioSpec | None = None,
) -> float:
    """States/s of the filter's decision alone at the sub-envs' current states, for the workload's
    actions (random, or the task policy's at these states; the fastest of ``rounds``)."""
    base = envs.base_env
    space = base.single_action_space
    if actions_from == "task":  # the shipped batched task policies read the env's arrays, not observations
        policy = batched_task_policy(spec.task_policy)
        actions = np.asarray(policy(base.unwrapped, np.arange(envs.num_envs), None), dtype=np.float32)
    else:
        rng = np.random.default_rng(seed)
        actions = rng.uniform(space.low, space.high, (envs.num_envs, *space.shape)).astype(np.float32)
    envs.decide(actions)
    best = np.inf
    for _ in range(rounds):
        start = time.perf_counter()
        envs.decide(actions)
        best = min(best, time.perf_counter() - start)
    return envs.num_envs / best


def batched_rates(vf: ValueFunction, count: int = 65_536, rounds: int = 5) -> dict[str, float]:
    """States/s of value+gradient and of value alone on ``count`` random states, the fastest of
    interleaved rounds (as benchmarks/filter_cost.py measures them)."""
    rng = np.random.default_rng(0)
    system = vf.system
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    timers = {
        "value_and_gradient": lambda: vf.value_and_gradient(states, params),
        "value": lambda: vf.value(states, params),
    }
    return {key: count / seconds for key, seconds in best_seconds(timers, rounds).items()}


def filtered_rates(
    spec: safe_envs.ScenarioSpec, sizes: list[int], seconds: float, budget: float, actions_from: str = "random"
) -> dict[str, float]:
    """Env-steps/s under the adaptive filter at each size, and at DECISION_SIZE the decision's rate
    against the batched network rates."""
    vf = load_value_function(spec.name)
    figures: dict[str, float] = {}
    decisions = float("nan")
    for size in sizes:
        envs = SafetyFilterVectorWrapper(spec.make_vector_env(size, vf), vf, mode="adaptive")
        figures[f"N = {size:,}"] = steps_per_second(
            envs, size, seconds, budget=budget, actions_from=actions_from, spec=spec
        )
        if size == DECISION_SIZE and not np.isnan(figures[f"N = {size:,}"]):
            decisions = decisions_per_second(envs, actions_from=actions_from, spec=spec)
        envs.close()
    network = batched_rates(vf)
    key = f"N = {DECISION_SIZE:,}"
    figures["decisions/s"] = decisions
    figures["decision share"] = decisions / network["value_and_gradient"]
    figures["steps / value rate"] = figures.get(key, np.nan) / network["value"]
    figures["value+gradient/s"] = network["value_and_gradient"]
    return figures


def print_table(title: str, rows: list[tuple[str, str, dict[str, float]]], formats: dict[str, str]) -> None:
    columns = list(rows[0][2])
    header = ["scenario", "opponent, actions", *columns]

    def show(key: str, value: float) -> str:
        return "-" if np.isnan(value) else formats.get(key, "{:,.0f}").format(value)

    table = [[name, opponent, *(show(key, rates[key]) for key in columns)] for name, opponent, rates in rows]
    widths = [max(len(str(line[i])) for line in [header, *table]) for i in range(len(header))]
    print(f"\n{title}")
    print(" | ".join(cell.ljust(width) for cell, width in zip(header, widths, strict=True)))
    print("-+-".join("-" * width for width in widths))
    for line in table:
        print(
            " | ".join(
                cell.rjust(width) if i > 1 else cell.ljust(width)
                for i, (cell, width) in enumerate(zip(line, widths, strict=True))
            )
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="numbers of sub-envs N")
    parser.add_argument(
        "--filtered-sizes", type=int, nargs="+", default=list(SIZES), help="numbers of sub-envs N under the filter"
    )
    parser.add_argument("--seconds", type=float, default=2.0, help="timed stepping per measurement")
    parser.add_argument("--budget", type=float, default=60.0, help="skip a size whose measurement takes longer (s)")
    parser.add_argument(
        "--scenarios", nargs="+", default=safe_envs.scenario_names(), choices=safe_envs.scenario_names()
    )
    parser.add_argument(
        "--actions",
        nargs="+",
        default=["random", "task"],
        choices=["random", "task"],
        help="the workloads: uniformly random actions, the scenario's task policy",
    )
    args = parser.parse_args()

    rows, filtered = [], []
    for name in args.scenarios:
        spec = safe_envs.get_scenario(name)
        variants = [("-", None, {})]
        if spec.worst_case_opponent:
            variants = [("worst case (network)", load_value_function(name), {}), *variants]
            variants[-1] = ("pure pursuit", None, {"pursuer": "pure_pursuit"})
        for actions_from in args.actions:
            for opponent, value_function, overrides in variants:
                label = f"{opponent}, {actions_from} actions"
                kwargs = spec.env_kwargs(value_function, **overrides)
                single = gym.make(spec.env_id, **kwargs)
                rates = {"single env": steps_per_second(single, 1, args.seconds, actions_from=actions_from, spec=spec)}
                single.close()
                for size in args.sizes:
                    envs = spec.make_vector_env(size, value_function, **overrides)
                    rates[f"N = {size:,}"] = steps_per_second(
                        envs, size, args.seconds, actions_from=actions_from, spec=spec
                    )
                    envs.close()
                rows.append((name, label, rates))
                print(f"{name} ({label}): " + ", ".join(f"{k} {rate:,.0f}" for k, rate in rates.items()), flush=True)
            label = f"{variants[0][0]}, {actions_from} actions"
            figures = filtered_rates(spec, args.filtered_sizes, args.seconds, args.budget, actions_from)
            filtered.append((name, label, figures))
            print(
                f"{name} ({label}), adaptive filter: " + ", ".join(f"{k} {v:,.3g}" for k, v in figures.items()),
                flush=True,
            )

    print_table("Unfiltered env-steps/s (vector env N sub-envs; 'single env': one gym.make env)", rows, {})
    print_table(
        f"Under the adaptive filter: env-steps/s; the decision alone at N = {DECISION_SIZE:,} (states/s), as a share "
        "of the batched value+gradient rate, and the filtered env-steps/s over the batched value-only rate",
        filtered,
        {"decision share": "{:.2f}", "steps / value rate": "{:.3f}"},
    )


if __name__ == "__main__":
    main()
