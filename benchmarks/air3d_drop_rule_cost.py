"""What ``ParamAir3D-v1``'s drop rule costs the native vector env, idle and with a core busy, in one run.

    python benchmarks/air3d_drop_rule_cost.py [--envs 64] [--steps 1500] [--rounds 3]

The ``-v1`` vector env (random β, the pure-pursuit pursuer: no network, so the env's own cost) is
stepped with the same random actions with ``recoverable_drops`` off and on, the two interleaved
over ``--rounds`` rounds; the fastest round of each is printed in env-steps/s. The run does it
once on an idle machine and once with a second process spinning on another core.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if __package__ in (None, ""):  # run as a file: the repository root holds the packages
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import safe_envs  # noqa: E402, F401  (registers the envs)
from benchmarks.filter_cost import one_core_busy  # noqa: E402


def fastest_rates(envs: int, steps: int, rounds: int) -> dict[bool, float]:
    """Env-steps/s without (False) and with (True) the rule: the fastest of interleaved rounds."""
    actions = np.random.default_rng(0).uniform(-5.5, 5.5, (steps, envs, 1)).astype(np.float32)
    vector_envs = {}
    for rule in (False, True):
        vector_envs[rule] = gym.make_vec(
            "ParamAir3D-v1", num_envs=envs, vectorization_mode="vector_entry_point", recoverable_drops=rule
        )
        vector_envs[rule].reset(seed=0)
    best = {False: 0.0, True: 0.0}
    for _ in range(rounds):
        for rule, vector_env in vector_envs.items():
            start = time.perf_counter()
            for action in actions:
                vector_env.step(action)
            best[rule] = max(best[rule], envs * steps / (time.perf_counter() - start))
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=1500, help="steps a round")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    if min(args.envs, args.steps, args.rounds) < 1:
        parser.error("--envs, --steps and --rounds must be positive")
    for load, condition in (("idle", contextlib.nullcontext), ("one core busy", one_core_busy)):
        with condition():
            rates = fastest_rates(args.envs, args.steps, args.rounds)
        change = 100 * (rates[True] / rates[False] - 1)
        print(f"{load}: {rates[False]:,.0f} env-steps/s without the rule, {rates[True]:,.0f} with it ({change:+.1f} %)")


if __name__ == "__main__":
    main()
