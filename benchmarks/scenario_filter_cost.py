"""What the default safety filter adds to one step of any scenario's env, idle and with one core busy.

    python benchmarks/scenario_filter_cost.py --scenario three_vehicle [--model DIR] [--steps 3000] [--rounds 5]

The scenario's own env (``ScenarioSpec.make_env``: its default opponent, e.g. the worst-case
pursuer) runs raw and inside ``SafetyFilterWrapper`` at the filter's defaults, under uniformly
random actions, in interleaved rounds of the same seeded steps; the figure is the median over
rounds of (filtered − raw) ms per step, first idle and then while a second process keeps one core
busy, in the same run. (``filter_cost.py`` holds Air3D's figures with its random pursuer, so that
only the filter queries the network; ``human_robot_filter_cost.py`` the human–robot crossing with
a goal-seeking robot.)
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
from filters import SafetyFilterWrapper, load_value_function


def ms_per_step(env, steps: int, seed: int = 0) -> float:
    """ms per ``env.step`` over ``steps`` seeded random actions (resetting where an episode ends)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    elapsed = 0.0
    for _ in range(steps):
        action = env.action_space.sample()
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    return 1e3 * elapsed / steps


def added_ms(raw, filtered, steps: int, rounds: int) -> tuple[float, float]:
    """(median added ms per step, median raw ms per step) over interleaved rounds."""
    ms_per_step(filtered, 50)  # warm-up: the filter measures its band on its first calls
    raw_ms, added = [], []
    for _ in range(rounds):
        raw_ms.append(ms_per_step(raw, steps // rounds))
        added.append(ms_per_step(filtered, steps // rounds) - raw_ms[-1])
    return float(np.median(added)), float(np.median(raw_ms))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", required=True, choices=safe_envs.scenario_names())
    parser.add_argument("--model", default=None, help="a model folder (default: the scenario's shipped model)")
    parser.add_argument("--steps", type=int, default=3000, help="steps per env, over the rounds")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    if args.steps < args.rounds or args.rounds < 1:
        parser.error(f"--steps ({args.steps}) must be at least --rounds ({args.rounds}), which must be positive")
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    spec = safe_envs.get_scenario(args.scenario)
    raw, filtered = spec.make_env(vf), SafetyFilterWrapper(spec.make_env(vf), vf)
    idle = added_ms(raw, filtered, args.steps, args.rounds)
    with one_core_busy():
        busy = added_ms(raw, filtered, args.steps, args.rounds)
    per_round = args.steps // args.rounds
    print(f"{args.scenario} ({vf.directory}), random actions, {args.rounds} rounds of {per_round} steps")
    print("| | idle | one core busy |\n|---|---|---|")
    print(f"| raw step (ms) | {idle[1]:.3f} | {busy[1]:.3f} |")
    print(f"| **the default filter adds (ms per step)** | {idle[0]:.3f} | {busy[0]:.3f} |")


if __name__ == "__main__":
    main()
