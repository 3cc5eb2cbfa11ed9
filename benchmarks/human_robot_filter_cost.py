"""What the human–robot filter (the trajectory check) adds to a step, idle and with one core busy.

    python benchmarks/human_robot_filter_cost.py [--episodes 6] [--rounds 3] [--opponent-steps default 0]

The robot heads for its goal (gain 3, ±2 rad/s) in the default crossing, so the check runs on
most steps and overrides on some: the per-step cost a user of this env pays. The raw env and the
filtered env run the same seeded episodes in interleaved rounds; the figure is the median over
rounds of (filtered − raw) ms per step, idle and while a second process keeps one core busy, in the
same run. It also prints the share of steps on which the check ran and on which it overrode.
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

import safe_envs  # noqa: F401
from benchmarks.filter_cost import one_core_busy
from filters import SafetyFilterWrapper, load_value_function


def goal_seeker(core) -> np.ndarray:
    offset = core.robot_goal - core.robot[:2]
    error = (np.arctan2(offset[1], offset[0]) - core.robot[2] + np.pi) % (2 * np.pi) - np.pi
    return np.array([np.clip(3.0 * error, -2.0, 2.0)], dtype=np.float32)


def episodes_ms(env: gym.Env, seeds: range) -> tuple[float, int, int]:
    """(ms per step, steps, overrides) over one episode per seed."""
    core = env.unwrapped
    elapsed, steps, overrides = 0.0, 0, 0
    for seed in seeds:
        env.reset(seed=seed)
        done = False
        while not done:
            action = goal_seeker(core)
            start = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            elapsed += time.perf_counter() - start
            steps += 1
            overrides += bool(info.get("filter_active", False))
            done = terminated or truncated
    return 1e3 * elapsed / steps, steps, overrides


def added_ms(vf, seeds: range, rounds: int, settings: list[dict]) -> tuple[list[float], list[float], int]:
    """Per filter setting: (median over rounds of the ms the filter adds per step, share of steps
    overridden), and the steps per round. The settings run in turns within each round, after the
    raw env, so that they share the machine's state."""
    raw = gym.make("ParamHumanRobot-v0")
    filtered = [SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), vf, **options) for options in settings]
    added = [[] for _ in settings]
    shares, steps = [0.0] * len(settings), 0
    for _ in range(rounds):
        raw_ms, _, _ = episodes_ms(raw, seeds)
        for index, env in enumerate(filtered):
            filtered_ms, steps, overrides = episodes_ms(env, seeds)
            added[index].append(filtered_ms - raw_ms)
            shares[index] = overrides / steps
    return [float(np.median(values)) for values in added], shares, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=80_000)
    parser.add_argument(
        "--opponent-steps",
        nargs="+",
        default=["default"],
        help="filter settings to compare in the same run: 'default' (the lowest belief the human can"
        " produce within the look-ahead), or a number of steps (0: the current belief)",
    )
    args = parser.parse_args()
    vf = load_value_function("human_robot")
    seeds = range(args.seed, args.seed + args.episodes)
    settings = [{} if steps == "default" else {"opponent_steps": int(steps)} for steps in args.opponent_steps]
    idle, shares, steps = added_ms(vf, seeds, args.rounds, settings)
    with one_core_busy():
        busy, _, _ = added_ms(vf, seeds, args.rounds, settings)
    print(
        f"trajectory check, goal-seeking robot, {args.episodes} default crossings ({steps} steps) x {args.rounds} "
        "rounds, idle and then with one core busy"
    )
    for name, idle_ms, busy_ms, share in zip(args.opponent_steps, idle, busy, shares, strict=True):
        print(
            f"  opponent_steps={name}: filter adds {idle_ms:.3f} ms per step idle, {busy_ms:.3f} ms with one core"
            f" busy; {share:.1%} of steps overridden"
        )


if __name__ == "__main__":
    main()
