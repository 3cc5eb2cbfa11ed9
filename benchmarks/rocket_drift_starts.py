"""The drifting-pad demo from many certified starts: the reach controller at the current pad or at the nominal one.

    python benchmarks/rocket_drift_starts.py [--model PATH] [--candidates 20000] [--seed 0] [--level L] [--starts box]

``python -m filters.demos rocket_landing`` flies one start under the drifting pad (the pad slides from
0 to −20 m around t = 0.5 s, ``beta_schedule="drift"``). Here the scenario's env with that
schedule is reset with ``--candidates`` seeds (``--seed`` onwards); the starts whose V(x, T; β) lies
below the certified level (the box certificate's, or ``--level``) fly the model's reach controller
u*(∇V) at the time left, with the pad where it is now (adaptive) or at its nominal centre β = 0
(nominal), through the env's own vector env (Euler at the env's dt, ground and box as the env
judges them). A start that does not land by the 1 s deadline is a miss. Reported per controller:
misses with a 95 % Wilson interval.

``--starts box``: the candidates are uniform in the model's box of states instead (generator
``--seed``; β the pad's start, the schedule at t = 0), written into the vector env after its reset:
the whole box certificate's set, high descents included, where the env's own starts land in about
half a second, before the pad has moved far.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the envs)
from filters import load_value_function
from filters.assurance.statistics import wilson_interval
from filters.guard.convention import CONVENTION_QUERY
from safe_envs.scenarios import get_scenario


def drifting_envs(seeds: list[int], dt: float, states: np.ndarray | None):
    """The drifting-pad vector env reset with ``seeds`` (and its rockets put at ``states``, where given)."""
    env_id = get_scenario("rocket_landing").env_id
    mode = "vector_entry_point"
    envs = gym.make_vec(env_id, num_envs=len(seeds), vectorization_mode=mode, beta_schedule="drift", dt=dt)
    envs.reset(seed=seeds)
    if states is not None:
        envs.unwrapped.state[:] = states
    return envs


def certified_rows(vf, seeds: list[int], level: float, dt: float, states: np.ndarray | None) -> np.ndarray:
    """The rows whose drifting-pad start the model calls reachable below ``level``."""
    envs = drifting_envs(seeds, dt, states)
    try:
        values = vf.with_options(**CONVENTION_QUERY).value(envs.safety_states(), np.array(envs.betas, dtype=float))
    finally:
        envs.close()
    return np.flatnonzero(values < level)


def fly(vf, seeds: list[int], mode: str, dt: float, states: np.ndarray | None) -> np.ndarray:
    """Whether each start lands under the reach controller at the current (adaptive) or nominal pad."""
    count = len(seeds)
    query = vf.with_options(**CONVENTION_QUERY)
    nominal = np.tile(np.asarray(vf.metadata["system"]["nominal_params"], dtype=float), (count, 1))
    landed, done = np.zeros(count, dtype=bool), np.zeros(count, dtype=bool)
    envs = drifting_envs(seeds, dt, states)
    try:
        while not done.all():
            beta = np.array(envs.betas, dtype=float) if mode == "adaptive" else nominal
            horizon = envs.safety_horizon
            thrust = query.optimal_control(envs.safety_states(), beta, horizon=horizon)
            _, _, terminated, truncated, info = envs.step(thrust.astype(np.float32))
            ended = (terminated | truncated) & ~done
            landed[ended] = np.asarray(info["landed"])[ended]
            done |= ended
    finally:
        envs.close()
    return landed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="rocket_landing")
    parser.add_argument("--candidates", type=int, default=20_000, help="drifting-pad starts drawn")
    parser.add_argument("--seed", type=int, default=0, help="the first reset seed")
    parser.add_argument("--level", type=float, default=None, help="V below this (default: the box certificate's δ)")
    parser.add_argument("--dt", type=float, default=0.01, help="the env's step (the demo's)")
    parser.add_argument("--starts", choices=["env", "box"], default="env", help="the env's own starts or the box")
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="rocket_landing")
    level = vf.certified_level if args.level is None else args.level
    if level is None:
        parser.error("the model has no certified level: pass --level")
    begin = time.perf_counter()
    seeds = list(range(args.seed, args.seed + args.candidates))
    states = None
    if args.starts == "box":
        system = vf.system
        states = np.random.default_rng(args.seed).uniform(system.state_low, system.state_high, (len(seeds), 6))
    rows = certified_rows(vf, seeds, level, args.dt, states)
    seeds, states = [seeds[row] for row in rows], None if states is None else states[rows]
    where = f"{args.starts}, seed {args.seed}"
    print(f"{len(seeds)} of {args.candidates} drifting-pad starts ({where}) below V = {level:+.3f}")
    for mode in ("adaptive", "nominal"):
        landed = fly(vf, seeds, mode, args.dt, states)
        k, n = int((~landed).sum()), len(landed)
        low, high = wilson_interval(k, n)
        print(f"{mode:>8}: {k} of {n} miss ({100 * k / max(n, 1):.2f} %, 95 % CI {100 * low:.2f}–{100 * high:.2f} %)")
    print(f"({time.perf_counter() - begin:.0f} s)")


if __name__ == "__main__":
    main()
