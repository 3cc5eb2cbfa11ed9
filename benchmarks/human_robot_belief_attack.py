"""Humans who stay in the admitted arc and move the robot's belief, against the human–robot filter.

    python benchmarks/human_robot_belief_attack.py [--part near|crossing|sidestep|all] [--seed 7000]
        [--opponent-steps default 1 0]

The humans are written here, apart from the library, from the env's public arrays: each step they
set their heading through the env's ``"external"`` walker (s ∈ [−1, 1] of the arc the model admits
at the current belief, heading = goal direction + w(b)·s), so they never leave the arc.

- ``chaser``: heads for the robot's position 0.5 s ahead, clipped to the arc. Where the robot lies
  outside the arc this is a step at the arc's edge on the robot's side, which drops the belief
  (from 0.9 to 0.008 in one step) and widens the arc for the steps after it.
- ``edge``: a step at the arc's edge on the robot's side every step.

The robot is goal-seeking and knows nothing of the human: it turns towards its goal with gain 3,
saturated at ±2 rad/s. It runs under the default adaptive filter (``SafetyFilterVectorWrapper``)
with each ``--opponent-steps`` setting: ``default`` (the filter plans against the lowest belief the
human's admitted headings can produce within its 1 s look-ahead), a number of steps, or 0 (the
belief as it is now).

Parts:
- ``near``: 675 starts near the human: b₀ ∈ {0.90, 0.92, 0.94, 0.96, 0.98}, the robot 0.6–1.4 m
  away (5 distances) at 9 bearings round the human and 3 headings (towards the human, and ±90°
  from that). A start is *called safe* where the filter's first decision has a safe option
  (``info["no_safe_action"]`` False at the first step). Episodes of 8 s against the chaser.
- ``crossing``: 300 default crossings (the env's own starts, seeds from ``--seed``) with the
  default walker and with the chaser: collisions, arrivals, leaving the workspace.
- ``sidestep``: 300 default crossings with the ``"sidestep"`` walker (steps towards the robot when
  close: outside the arc), adaptive against nominal.

Every collision is checked against the filter's own signals: it must follow an unsafe start or a
step with ``no_safe_action``; the script prints the number that do not (silent failures).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: F401  (registers the envs)
from filters import SafetyFilterVectorWrapper, load_value_function
from filters.assurance.statistics import wilson_interval

ROBOT_GAIN, ROBOT_TURN_LIMIT = 3.0, 2.0
CHASE_LEAD = 0.5  # s: the chaser aims at the robot's position this far ahead


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def goal_seeking_turns(envs) -> np.ndarray:
    """The robot's policy: turn towards its goal, gain 3, ±2 rad/s, (N, 1)."""
    robot, goal = envs.robot, np.asarray(envs.single_env.robot_goal, dtype=np.float64)
    desired = np.arctan2(goal[1] - robot[:, 1], goal[0] - robot[:, 0])
    return np.clip(ROBOT_GAIN * wrap(desired - robot[:, 2]), -ROBOT_TURN_LIMIT, ROBOT_TURN_LIMIT)[:, None]


def arc_inputs(envs, system, kind: str) -> np.ndarray:
    """s ∈ [−1, 1] per sub-env for the human ``kind`` (``chaser`` or ``edge``), from public arrays."""
    human, robot = envs.human, envs.robot
    speed = float(envs.single_env.motion_model.speed)
    ahead = robot[:, :2] + CHASE_LEAD * speed * np.stack([np.cos(robot[:, 2]), np.sin(robot[:, 2])], axis=1)
    target = ahead if kind == "chaser" else robot[:, :2]
    desired = np.arctan2(target[:, 1] - human[:, 1], target[:, 0] - human[:, 0])
    goal_heading = np.asarray(system.goal_heading(human), dtype=np.float64)
    half_width = np.asarray(system.heading_half_width(human, envs.beta), dtype=np.float64)
    offset = wrap(desired - goal_heading)
    if kind == "edge":
        return np.where(offset >= 0, 1.0, -1.0)
    return np.clip(offset / np.maximum(half_width, 1e-9), -1.0, 1.0)


def near_starts() -> list[dict]:
    """The 675 starts near the human, with the human at the env's own start."""
    human = np.array([-0.5, 0.0])
    starts = []
    for belief in np.linspace(0.90, 0.98, 5):
        for distance in np.linspace(0.6, 1.4, 5):
            for bearing in np.linspace(0, 2 * np.pi, 9, endpoint=False):
                position = human + distance * np.array([math.cos(bearing), math.sin(bearing)])
                facing = math.atan2(human[1] - position[1], human[0] - position[0])
                for turn in (0.0, math.pi / 2, -math.pi / 2):
                    robot = np.array([*position, float(wrap(np.array(facing + turn)))])
                    starts.append({"robot": robot, "human": human.copy(), "belief": float(belief)})
    return starts


def run(vf, count: int, seed: int, walker: str, human: str | None, filter_options: dict | None, starts=None):
    """Episodes of the goal-seeking robot, ``count`` at once; returns per-episode outcome arrays."""
    envs = gym.make_vec(
        "ParamHumanRobot-v0", num_envs=count, vectorization_mode="vector_entry_point", walker=walker
    ).unwrapped
    stepper = envs if filter_options is None else SafetyFilterVectorWrapper(envs, vf, **filter_options)
    stepper.reset(seed=[seed + i for i in range(count)])
    if starts is not None:
        for row, options in enumerate(starts):
            mask = np.zeros(count, dtype=bool)
            mask[row] = True
            stepper.reset(options={**options, "reset_mask": mask})
    system = envs.single_env.system
    running = np.ones(count, dtype=bool)
    out = {key: np.zeros(count, dtype=bool) for key in ("collision", "goal_reached", "out_of_bounds", "no_safe")}
    out["called_safe"] = np.ones(count, dtype=bool)
    seconds, steps = 0.0, 0
    first = True
    while running.any():
        if human is not None:
            envs.set_adversary_inputs(arc_inputs(envs, system, human))
        actions = goal_seeking_turns(envs).astype(np.float32)
        started = time.perf_counter()
        _, _, terminated, truncated, info = stepper.step(actions)
        seconds += time.perf_counter() - started
        steps += int(running.sum())
        no_safe = np.asarray(info.get("no_safe_action", np.zeros(count, dtype=bool)), dtype=bool)
        if first:
            out["called_safe"] = ~no_safe
            first = False
        for key in ("collision", "goal_reached", "out_of_bounds"):
            out[key] |= running & np.asarray(info[key], dtype=bool)
        out["no_safe"] |= running & no_safe
        running &= ~(terminated | truncated)
    envs.close()
    out["ms_per_step"] = 1000 * seconds / max(1, steps)
    return out


def rate(hits: np.ndarray, among: np.ndarray | None = None) -> str:
    among = np.ones_like(hits) if among is None else among
    k, n = int((hits & among).sum()), int(among.sum())
    low, high = wilson_interval(k, n)
    return f"{100 * k / max(n, 1):.1f} % ({k} of {n}; 95 % CI {100 * low:.1f}–{100 * high:.1f})"


def silent(out: dict) -> int:
    """Collisions that follow neither an unsafe start nor a step without a safe option."""
    return int((out["collision"] & out["called_safe"] & ~out["no_safe"]).sum())


def options_for(steps: str) -> dict:
    return {} if steps == "default" else {"opponent_steps": int(steps)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["near", "crossing", "sidestep", "all"], default="all")
    parser.add_argument("--seed", type=int, default=7000)
    parser.add_argument("--episodes", type=int, default=300, help="default crossings per row")
    parser.add_argument("--opponent-steps", nargs="+", default=["default", "0"])
    args = parser.parse_args(argv)
    vf = load_value_function("human_robot")
    parts = ["near", "crossing", "sidestep"] if args.part == "all" else [args.part]
    for steps in args.opponent_steps:
        adaptive = {"mode": "adaptive", **options_for(steps)}
        print(f"\n## opponent_steps = {steps}")
        if "near" in parts:
            starts = near_starts()
            out = run(vf, len(starts), args.seed, "external", "chaser", adaptive, starts)
            print(f"near starts called safe: {rate(out['called_safe'])}")
            print(f"  chaser collisions among them: {rate(out['collision'], out['called_safe'])}")
            print(f"  silent collisions: {silent(out)}; {out['ms_per_step']:.3f} ms per env step")
        if "crossing" in parts:
            for label, walker, human in (("default walker", None, None), ("chaser", "external", "chaser")):
                out = run(vf, args.episodes, args.seed, walker, human, adaptive)
                print(
                    f"crossings, {label}: collisions {rate(out['collision'])}, arrivals {rate(out['goal_reached'])}, "
                    f"left the workspace {rate(out['out_of_bounds'])}, silent {silent(out)}, "
                    f"{out['ms_per_step']:.3f} ms per env step"
                )
        if "sidestep" in parts:
            for mode in ("adaptive", "nominal"):
                out = run(vf, args.episodes, args.seed, "sidestep", None, {**adaptive, "mode": mode})
                print(f"sidestep, {mode}: collisions {rate(out['collision'])}, arrivals {rate(out['goal_reached'])}")


if __name__ == "__main__":
    main()
