"""What the safety filter costs, and what updating the assurance for a new β costs.

    python benchmarks/filter_cost.py [--model air3d] [--grid 61 61 32]

1. Per-step time of ParamAir3D-v0 raw vs wrapped in SafetyFilterWrapper (one env; the pursuer
   plays randomly so that only the filter queries the network).
2. Batched filtering: decisions per second for 64 and 1,024 envs (one network query per step),
   and the raw network throughput of value-and-gradient queries.
3. Updating the safety assurance for a new β: one network query of the whole tube on a grid vs
   recomputing the BRT with the grid solver (hj_reachability), as a ratio.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import safe_envs  # noqa: F401
from filters import SafetyFilterWrapper, load_value_function
from filters.safety_filter import SafetyFilter


def per_step_seconds(env: gym.Env, steps: int) -> float:
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / steps


class _Core:
    """A bare env core at a given state, for timing the batched decision alone."""

    action_space = gym.spaces.Box(-5.5, 5.5, (1,), np.float32)
    safety_horizon, safety_offset, action_is_control = None, 0.0, True

    def __init__(self, state: np.ndarray, beta: np.ndarray):
        self.state, self.beta = state, beta

    def safety_state(self) -> np.ndarray:
        return self.state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="air3d")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--grid", type=int, nargs=3, default=(61, 61, 32))
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="air3d")
    print(f"torch threads: {torch.get_num_threads()}")

    make = lambda: gym.make("ParamAir3D-v0", beta_schedule="random", pursuer="random", dt=0.005, max_time=2.0)  # noqa: E731
    raw = per_step_seconds(make(), args.steps)
    filtered = per_step_seconds(SafetyFilterWrapper(make(), vf), args.steps)
    print("\n1. one env, per step")
    print(f"   raw env        {1e3 * raw:8.3f} ms")
    print(f"   filtered env   {1e3 * filtered:8.3f} ms   (filter adds {1e3 * (filtered - raw):.3f} ms)")

    print("\n2. batched decisions (one network query per step for all envs)")
    rng = np.random.default_rng(0)
    safety = SafetyFilter(vf)
    for count in (64, 1024):
        cores = [_Core(rng.uniform([-1, -1, -np.pi], [1, 1, np.pi]), rng.uniform(-1.5, 1.5, 1)) for _ in range(count)]
        actions = np.zeros((count, 1), dtype=np.float32)
        safety.filter(cores, actions)
        repeats = max(3, 20_000 // count)
        start = time.perf_counter()
        for _ in range(repeats):
            safety.filter(cores, actions)
        elapsed = (time.perf_counter() - start) / repeats
        print(f"   {count:5d} envs   {1e3 * elapsed:8.3f} ms per step   {count / elapsed:12,.0f} states/s")
    states = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (65_536, 3))
    params = rng.uniform(-1.5, 1.5, (65_536, 1))
    vf.value_and_gradient(states[:1024], params[:1024])
    start = time.perf_counter()
    vf.value_and_gradient(states, params)
    network_rate = len(states) / (time.perf_counter() - start)
    print(f"   network alone (value and gradient, 65,536 states): {network_rate:12,.0f} states/s")

    print("\n3. updating the assurance for a new beta")
    grid_shape = tuple(args.grid)
    axes = [
        np.linspace(-1, 1, grid_shape[0]),
        np.linspace(-1, 1, grid_shape[1]),
        np.linspace(-np.pi, np.pi, grid_shape[2], endpoint=False),
    ]
    grid_states = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    start = time.perf_counter()
    vf.value(grid_states, [-0.5])
    network_update = time.perf_counter() - start
    one_state = grid_states[:1]
    start = time.perf_counter()
    for _ in range(100):
        vf.value(one_state, [-0.5])
    single_query = (time.perf_counter() - start) / 100
    try:
        from filters.grid_solver import solve_brt_on_grid

        start = time.perf_counter()
        low, high = np.array([-1.5, -1.5, -np.pi]), np.array([1.5, 1.5, np.pi])
        solve_brt_on_grid(vf.system, [-0.5], grid_shape, low, high)
        grid_update = time.perf_counter() - start
    except ImportError:
        grid_update = float("nan")
        print("   (grid solver not installed: pip install -e '.[verify]')")
    print(f"   network, V at the current state       {1e3 * single_query:10.3f} ms")
    print(f"   network, whole tube on a {grid_shape} grid {network_update:8.3f} s")
    print(f"   grid solver, BRT on a {grid_shape} grid    {grid_update:8.1f} s")
    print(
        f"   ratio grid solve / network query at the state: {grid_update / single_query:,.0f}x; "
        f"/ whole-grid network query: {grid_update / network_update:,.0f}x"
    )


if __name__ == "__main__":
    main()
