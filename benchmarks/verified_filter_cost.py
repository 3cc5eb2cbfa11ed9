"""The verified filter mode: what it adds to a step against the default filter, and how it fares
from proved states against the worst-case pursuer.

    python benchmarks/verified_filter_cost.py [--cells trained_models/air3d/proved_cells.npz]
        [--steps 16000] [--rounds 4] [--warm-steps 10000] [--clock cpu|wall] [--busy]
        [--episodes 500] [--episode-steps 100]

1. **Cost per step**, in the same run, in interleaved rounds: the raw ``ParamAir3D-v0`` env
   (constant β, random pursuer, a random policy action), the env under the default
   :class:`filters.SafetyFilterWrapper`, and under
   :class:`filters.assurance.verified_filter.VerifiedFilterWrapper` in its default mode (the proof
   file's look-up) and with ``bound_policy=True`` (bounds at the state). Each step is timed in the
   process's CPU time, which other processes' load leaves alone, and over many episodes (16,000
   steps are 20 episodes of 2 s): the verified filter's cost depends on where its own decisions
   take the state, and a few hundred steps see a single stretch of one episode. It prints the ms
   each filter adds to a step (median over rounds), their ratio and the share of steps each
   filter overrides: first from a cold start (100 steps after the first reset), then again after
   ``--warm-steps`` more steps of every env (the kept (cell, control sub-interval) proofs of
   ``bound_policy=True`` fill as it runs), with how many boxes the kept proofs bounded and their
   memory. ``--busy`` times the cold phase again while a second process spins on one core, and
   ``--clock wall`` times by the wall clock (on an otherwise idle machine: what a user waits).
2. **CPU cost per decision by path**: one state at a time (``VerifiedFilter.decide_one``, the
   wrapper's per-step path), drawn in ANY_CONTROL cells (the policy passes on a look-up), in the
   other proved cells, and outside the proved cells.
3. **Episodes from proved states**: ``--episodes`` states drawn uniformly from the proof file's
   proved cells, kept where V ≥ δ, each stepped ``--episode-steps`` steps of the env's Euler step
   under the verified filter in its default mode (``bound_policy=False``; a random policy action each step)
   against the worst-case pursuer (d* from V's gradient), in one batch. It prints the collisions,
   the steps whose applied action was not proved, the steps taken outside the proved cells and the
   states that left S, and the collisions and exits from S so far at each multiple of the model's
   horizon T (a claim names its length: the proof's promise ends where a state reaches S's
   unproved part, which episodes of several horizons do).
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

import safe_envs  # noqa: F401  (registers the envs)
from benchmarks.filter_cost import one_core_busy
from filters import SafetyFilterWrapper, load_value_function
from filters.assurance.verified_filter import VerifiedFilter, VerifiedFilterWrapper
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import ANY_CONTROL, INTO_S, PROVED_KINDS, SAFE, ProvedCells

CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def _seconds_per_step(
    env: gym.Env, steps: int, rng: np.random.Generator, overrides: list | None = None, clock: str = "cpu"
) -> float:
    """The env's mean seconds per step under random actions, by ``clock`` (the process's CPU time
    or the wall clock); appends the share of steps the filter overrode to ``overrides``."""
    elapsed, active = 0.0, 0
    now = CLOCKS[clock]
    for _ in range(steps):
        action = rng.uniform(-5.5, 5.5, (1,)).astype(np.float32)
        start = now()
        _, _, terminated, truncated, info = env.step(action)
        elapsed += now() - start
        active += bool(info.get("filter_active", False))
        if terminated or truncated:
            env.reset()
    if overrides is not None:
        overrides.append(active / steps)
    return elapsed / steps


def step_costs(
    vf, cells: ProvedCells, steps: int, rounds: int, warm_steps: int = 0, clock: str = "cpu"
) -> dict[str, dict[str, float]]:
    """Per phase ("cold", then "steady" after ``warm_steps`` more untimed steps where that is > 0):
    the median ms per step of the raw env and under each filter, the filters' added ms, their
    ratio, and the kept pair proofs' bounded boxes and bytes."""

    def make():
        return gym.make("ParamAir3D-v0", beta_schedule="constant", pursuer="random", max_time=2.0)

    envs = {
        "raw": make(),
        "default": SafetyFilterWrapper(make(), vf),
        "verified": VerifiedFilterWrapper(make(), vf, cells=cells),
        "verified_bounds": VerifiedFilterWrapper(make(), vf, cells=cells, bound_policy=True),
    }
    rngs = {name: np.random.default_rng(1) for name in envs}
    for name, env in envs.items():
        env.reset(seed=0)
        _seconds_per_step(env, 100, rngs[name])  # warm-up
    kept = envs["verified_bounds"].verified_filter.cell_controls
    phases = {}
    for phase in ("cold", "steady") if warm_steps > 0 else ("cold",):
        if phase == "steady":
            for name, env in envs.items():
                _seconds_per_step(env, warm_steps, rngs[name])
        times: dict[str, list[float]] = {name: [] for name in envs}
        overrides: dict[str, list[float]] = {name: [] for name in envs}
        for _ in range(rounds):
            for name, env in envs.items():
                seconds = _seconds_per_step(env, max(1, steps // rounds), rngs[name], overrides[name], clock)
                times[name].append(1e3 * seconds)
        raw = np.array(times["raw"])
        row = {f"{name}_step_ms": float(np.median(values)) for name, values in times.items()}
        row.update({f"{name}_overrides": float(np.mean(values)) for name, values in overrides.items()})
        row["default_added_ms"] = float(np.median(np.array(times["default"]) - raw))
        for name in ("verified", "verified_bounds"):
            row[f"{name}_added_ms"] = float(np.median(np.array(times[name]) - raw))
            row[f"{name}_ratio"] = row[f"{name}_added_ms"] / max(row["default_added_ms"], 1e-9)
        row["kept_boxes"] = float(kept.bounded if kept is not None else 0)
        row["kept_bytes"] = float(kept.memory_bytes if kept is not None else 0)
        phases[phase] = row
    return phases


def path_costs(vf, cells: ProvedCells, count: int, rng: np.random.Generator) -> dict[str, float]:
    """ms of one single-state decision (``decide_one``) by where the state lies: in an ANY_CONTROL
    cell (a look-up), in another proved cell, and in S outside the proved cells (a bound or four)."""
    choosers = {
        policy: VerifiedFilter(vf, cells=cells, dt=float(cells.extra["dt"]), bound_policy=policy)
        for policy in (True, False)
    }
    row = {}
    for name, kinds in (("any_control_cell", (ANY_CONTROL,)), ("candidate_cell", (INTO_S, SAFE)), ("no_cell", None)):
        if kinds is None:
            points = rng.uniform(cells.box_low, cells.box_high, (20 * count, 4))
            kind, _, _ = cells.lookup(points)
            points = points[~np.isin(kind, PROVED_KINDS)][:count]
        else:
            points = proved_starts(vf, cells, count, rng, kinds)
        if not len(points):
            continue
        policy = rng.uniform(-5.5, 5.5, (len(points), 1)).astype(np.float32)
        for bound_policy, chooser in choosers.items():
            started = time.process_time()
            for point, action in zip(points, policy, strict=True):
                chooser.decide_one(point[:3], point[3:], action)
            row[f"{name} (bound_policy={bound_policy})"] = 1e3 * (time.process_time() - started) / len(points)
    return row


def proved_starts(vf, cells: ProvedCells, count: int, rng: np.random.Generator, kinds=PROVED_KINDS) -> np.ndarray:
    """``count`` states (count, 4) uniform in the cells of ``kinds`` (by volume), with V ≥ δ."""
    rows = np.flatnonzero(np.isin(cells.kind, kinds))
    if not len(rows):
        return np.zeros((0, 4))
    weights = np.exp2(-4.0 * cells.depth[rows])
    low, high = cells.cell_bounds(cells.depth[rows], cells.index[rows])
    network = NumpyValueNetwork.from_network(vf.network, dtype=np.float64)
    found = [np.zeros((0, 4))]
    for _ in range(100):  # a few rounds give count states unless S holds almost none of these cells
        if sum(len(f) for f in found) >= count:
            break
        pick = rng.choice(len(rows), 4 * count, p=weights / weights.sum())
        points = low[pick] + rng.uniform(0, 1, (len(pick), 4)) * (high[pick] - low[pick])
        found.append(points[network.value(points[:, :3], vf.horizon, points[:, 3:]) >= cells.level])
    return np.concatenate(found)[:count]


def episodes(vf, cells: ProvedCells, count: int, steps: int, seed: int) -> dict[str, float]:
    """Batched episodes from proved states under the verified filter against the worst-case pursuer."""
    system = vf.system
    rng = np.random.default_rng(seed)
    start = proved_starts(vf, cells, count, rng)
    states, params = start[:, :3].copy(), start[:, 3:].copy()
    chooser = VerifiedFilter(vf, cells=cells, dt=float(cells.extra["dt"]), bound_policy=False)
    network = chooser.bounds.network
    pursuer = vf.with_options(outside_states="clamp")  # beyond the box (unproved states only): its edge
    alive = np.ones(count, dtype=bool)
    totals = {"collisions": 0, "unproved_steps": 0, "outside_cells_steps": 0, "left_s": 0, "steps": 0}
    horizon_steps = max(1, round(vf.horizon / chooser.dt))  # the model's horizon T in env steps
    totals["by_horizon"] = []  # (steps so far, collisions so far, steps that left S so far) at each multiple of T
    started = time.perf_counter()
    for step in range(steps):
        policy = rng.uniform(-5.5, 5.5, (int(alive.sum()), 1)).astype(np.float32)
        applied, details = chooser.decide(states[alive], params[alive], policy)
        control = system.control_set.project(applied.astype(np.float64), states[alive], params[alive])
        d = np.asarray(pursuer.optimal_disturbance(states[alive], params[alive]), dtype=np.float64)
        following = system.euler_step(states[alive], control, d, params[alive], chooser.dt)
        totals["steps"] += int(alive.sum())
        totals["unproved_steps"] += int(np.sum(~details["proved"]))
        totals["outside_cells_steps"] += int(np.sum(details["outside_proved_cells"]))
        totals["left_s"] += int(np.sum(network.value(following, vf.horizon, params[alive]) < chooser.level))
        states[alive] = following
        hit = np.hypot(following[:, 0], following[:, 1]) <= system.collision_radius
        totals["collisions"] += int(hit.sum())
        alive[np.flatnonzero(alive)[hit]] = False
        if (step + 1) % horizon_steps == 0 or step + 1 == steps:
            totals["by_horizon"].append((step + 1, totals["collisions"], totals["left_s"]))
    totals["seconds"] = time.perf_counter() - started
    totals["episodes"] = count
    return totals


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default="trained_models/air3d/proved_cells.npz")
    parser.add_argument("--steps", type=int, default=16000, help="timed steps per env, over all rounds")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--warm-steps", type=int, default=10000, help="untimed steps per env before the steady phase")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--episode-steps", type=int, default=100)
    parser.add_argument("--path-states", type=int, default=200, help="states per path of the decision's cost")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu", help="time by CPU time or the wall clock")
    parser.add_argument(
        "--busy", action="store_true", help="then time the cold phase again with a second process spinning on one core"
    )
    args = parser.parse_args(argv)
    vf = load_value_function("air3d")
    cells = ProvedCells.load(args.cells, tuple(vf.system.periodic_dims))
    if args.steps:
        phases = step_costs(vf, cells, args.steps, args.rounds, args.warm_steps, args.clock)
        if args.busy:
            with one_core_busy():
                phases["cold, one core busy"] = step_costs(vf, cells, args.steps, args.rounds, 0, args.clock)["cold"]
        for phase, row in phases.items():
            print(
                f"{phase}: {args.clock} ms per step: raw {row['raw_step_ms']:.3f}, "
                f"default filter +{row['default_added_ms']:.3f} (overrides {row['default_overrides']:.1%}); "
                f"kept pair proofs: {row['kept_boxes']:.0f} boxes bounded, "
                f"{row['kept_bytes'] / 2**20:.1f} MiB"
            )
            for name in ("verified", "verified_bounds"):
                print(
                    f"  {name} (bound_policy={name == 'verified_bounds'}): +{row[f'{name}_added_ms']:.3f} ms, "
                    f"{row[f'{name}_ratio']:.2f}x the default filter's added cost, "
                    f"overrides {row[f'{name}_overrides']:.1%}"
                )
    if args.path_states:
        paths = path_costs(vf, cells, args.path_states, np.random.default_rng(args.seed))
        print("ms per single-state decision: " + ", ".join(f"{k} {v:.3f}" for k, v in paths.items()))
    if args.episodes:
        totals = episodes(vf, cells, args.episodes, args.episode_steps, args.seed)
        print(
            f"{totals['episodes']} episodes x {args.episode_steps} steps from proved states, worst-case pursuer: "
            f"{totals['collisions']} collisions, {totals['unproved_steps']} of {totals['steps']} steps unproved, "
            f"{totals['outside_cells_steps']} outside the proved cells, {totals['left_s']} left S "
            f"({totals['seconds']:.0f} s)"
        )
        dt = float(cells.extra["dt"])
        so_far = [f"after {n * dt:g} s, {c} collisions, {left} steps left S" for n, c, left in totals["by_horizon"]]
        print("  so far: " + "; ".join(so_far))


if __name__ == "__main__":
    main()
