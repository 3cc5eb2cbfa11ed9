"""What the vector filter's decision costs per step at the sizes SB3 trains with, idle and with one core busy.

    python benchmarks/vector_filter_decision.py [--scenarios air3d ...] [--sizes 16 64] [--rounds 5]

For each scenario, a native vector env of N sub-envs (the rollout evaluation's settings, the
scenario's default opponent) steps under ``SafetyFilterVectorWrapper`` (adaptive, default method)
with uniformly random actions, and every tenth step's sub-env states, β and actions are kept (64
snapshots). The figure is the time of ``SafetyFilterVectorWrapper.decide`` on those snapshots, in
µs per decision for all N sub-envs (the median over rounds of the mean over snapshots), first idle
and then while a second process keeps one core busy, in the same run. It is what the filter adds
to each step of an SB3 ``VecEnv`` of N envs, less the worst-case opponent's reuse of its forward
pass (``benchmarks/rl_under_filter.py`` times whole PPO runs, whose rounds spread by ±10 % on a
shared 2-core machine; this isolates the filter's own part). The human–robot trajectory check takes
about 1 ms per sub-env under random actions, so its rows take most of a run's few minutes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs
from benchmarks.filter_cost import one_core_busy
from filters import SafetyFilterVectorWrapper, load_value_function
from filters.guard.vector_wrapper import VectorEnvRows

SNAPSHOTS = 64


def decision_inputs(scenario: str, size: int, seed: int = 0) -> tuple[SafetyFilterVectorWrapper, list[tuple]]:
    """The wrapped vector env and ``SNAPSHOTS`` (states, β used, actions, time-to-go) along a seeded rollout."""
    spec = safe_envs.get_scenario(scenario)
    vf = load_value_function(scenario)
    envs = SafetyFilterVectorWrapper(spec.make_vector_env(size, vf), vf, mode="adaptive")
    base = envs.base_env
    space = base.single_action_space
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    snapshots = []
    for step in range(10 * SNAPSHOTS):
        actions = rng.uniform(space.low, space.high, (size, *space.shape)).astype(np.float32)
        if step % 10 == 0:
            snapshots.append((base.safety_states().copy(), envs.beta_used().copy(), actions, base.safety_horizon))
        envs.step(actions)
    return envs, snapshots


def decision_us(envs: SafetyFilterVectorWrapper, snapshots: list[tuple], rounds: int, repeats: int = 2) -> float:
    """Median over ``rounds`` of the mean µs of one decision over the snapshots (each ``repeats`` times)."""
    # the rows the wrapper itself gives a native vector env's decision: its arrays, read by row
    safety_filter, rows = envs.safety_filter, VectorEnvRows(envs.base_env)
    times = []
    for _ in range(rounds + 1):  # the first round warms the caches and is dropped
        start = time.perf_counter()
        for _ in range(repeats):
            for states, params, actions, horizon in snapshots:
                safety_filter.decide(states, params, actions, horizon, rows)
        times.append(1e6 * (time.perf_counter() - start) / (repeats * len(snapshots)))
    return float(np.median(times[1:]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--scenarios", nargs="+", default=safe_envs.scenario_names(), choices=safe_envs.scenario_names()
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64], help="numbers of sub-envs N")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    cases = [(name, size, *decision_inputs(name, size)) for name in args.scenarios for size in args.sizes]
    idle = [decision_us(envs, snapshots, args.rounds) for _, _, envs, snapshots in cases]
    with one_core_busy():
        busy = [decision_us(envs, snapshots, args.rounds) for _, _, envs, snapshots in cases]
    print("\n| scenario | N | µs per decision, idle | one core busy | µs per sub-env, idle |")
    print("|---|---|---|---|---|")
    for (name, size, _, _), quiet, loaded in zip(cases, idle, busy, strict=True):
        print(f"| {name} | {size} | {quiet:,.0f} | {loaded:,.0f} | {quiet / size:,.1f} |")


if __name__ == "__main__":
    main()
