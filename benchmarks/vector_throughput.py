"""Env-steps per second of the native vector envs, for every scenario, in one run.

    python benchmarks/vector_throughput.py [--sizes 1 64 1024 8192] [--seconds 2] [--scenarios air3d ...]

Each scenario runs with the rollout evaluation's settings (``ScenarioSpec.env_kwargs``) and its
shipped value function where its opponent plays the worst case (Air3D, three vehicles: one
batched query per step for all N sub-envs), under uniformly random actions, autoresets included.
Those two run once more with the pure-pursuit opponent, without the network: what the env itself
costs. For reference the same run times one single env (``gym.make``), the way N single envs step
today.

Unfiltered: no safety filter wraps the envs.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import safe_envs
from filters import load_value_function

SIZES = (1, 64, 1024, 8192)


def steps_per_second(env: gym.Env | gym.vector.VectorEnv, num_envs: int, seconds: float, seed: int = 0) -> float:
    """Env-steps/s (sub-env steps, autoresets included) of ``env`` under random actions."""
    env.reset(seed=seed)
    space = env.action_space
    rng = np.random.default_rng(seed)
    actions = rng.uniform(space.low, space.high, (8, *space.shape)).astype(np.float32)
    vector = isinstance(env, gym.vector.VectorEnv)
    for action in actions[:2]:  # warm-up
        result = env.step(action)
        if not vector and (result[2] or result[3]):
            env.reset()
    steps, start = 0, time.perf_counter()
    while True:
        result = env.step(actions[steps % len(actions)])
        steps += 1
        if not vector and (result[2] or result[3]):
            env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= 3:
            return num_envs * steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="numbers of sub-envs N")
    parser.add_argument("--seconds", type=float, default=2.0, help="timed stepping per measurement")
    parser.add_argument(
        "--scenarios", nargs="+", default=safe_envs.scenario_names(), choices=safe_envs.scenario_names()
    )
    args = parser.parse_args()

    rows = []
    for name in args.scenarios:
        spec = safe_envs.get_scenario(name)
        variants = [("-", None, {})]
        if spec.worst_case_opponent:
            variants = [("worst case (network)", load_value_function(name), {}), *variants]
            variants[-1] = ("pure pursuit", None, {"pursuer": "pure_pursuit"})
        for opponent, value_function, overrides in variants:
            kwargs = spec.env_kwargs(value_function, **overrides)
            single = gym.make(spec.env_id, **kwargs)
            rates = {"single env": steps_per_second(single, 1, args.seconds)}
            single.close()
            for size in args.sizes:
                envs = spec.make_vector_env(size, value_function, **overrides)
                rates[f"N = {size:,}"] = steps_per_second(envs, size, args.seconds)
                envs.close()
            rows.append((name, opponent, rates))
            print(f"{name} ({opponent}): " + ", ".join(f"{key} {rate:,.0f}" for key, rate in rates.items()), flush=True)

    columns = list(rows[0][2])
    header = ["scenario", "opponent", *columns]
    table = [[name, opponent, *(f"{rates[key]:,.0f}" for key in columns)] for name, opponent, rates in rows]
    widths = [max(len(str(line[i])) for line in [header, *table]) for i in range(len(header))]
    print("\nUnfiltered env-steps/s (vector env N sub-envs; 'single env': one gym.make env)")
    print(" | ".join(cell.ljust(width) for cell, width in zip(header, widths, strict=True)))
    print("-+-".join("-" * width for width in widths))
    for line in table:
        print(
            " | ".join(
                cell.rjust(width) if i > 1 else cell.ljust(width)
                for i, (cell, width) in enumerate(zip(line, widths, strict=True))
            )
        )


if __name__ == "__main__":
    main()
