"""What the safety filter costs where users run it: idle, and with one core kept busy.

    python benchmarks/filter_cost.py [--model air3d] [--steps 3000] [--ppo-steps 4096] [--grid-solver] [--chunk-parts]

Every figure is measured twice in the same run: on an idle machine, and while a second process
started by this benchmark keeps one core busy (as SB3 training or another env process does).

1. The time the filter adds to one ``ParamAir3D-v0`` step (random pursuer, so that only the
   filter queries the network), raw env vs the env in ``SafetyFilterWrapper``, for the
   gradient and the look-ahead filter.
2. Batched value and gradient: states/s on 65,536 states, and the network's FLOP rate as a
   share of the same run's dense float32 matmul rate (the limit on this machine), for the
   library's CPU path (numpy, chunks over threads) and for torch's pass.
3. PPO steps/s under the adaptive filter and without it (``filters.rl.train_agent.train``).
4. With ``--chunk-parts`` (and nothing else): one chunk of the batched numpy pass on one
   thread, part by part, and the FLOP share its sines and cosines leave at most.
5. With ``--grid-solver`` (idle only): updating the assurance for a new β by one network query
   vs recomputing the BRT with hj_reachability.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager

import gymnasium as gym
import numpy as np
import torch

import safe_envs  # noqa: F401
from filters import SafetyFilterWrapper, load_value_function
from filters.model.value_function import CHUNK, ValueFunction


@contextmanager
def one_core_busy():
    """A second process spinning on one core for the duration of the block."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    time.sleep(0.5)
    try:
        yield
    finally:
        spinner.kill()
        spinner.wait()


def _round_seconds(env: gym.Env, steps: int) -> float:
    """Mean time of one step over ``steps`` steps (resets excluded); the env keeps its episode."""
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    elapsed = 0.0
    for _ in range(steps):
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    return elapsed / steps


def step_times_ms(vf: ValueFunction, steps: int, rounds: int = 9) -> dict[str, float]:
    """Median ms per step of the raw env and of the env under the gradient and the look-ahead
    filter. The three are measured in interleaved rounds, so that a change of the machine's load
    during the run shifts all three alike; the added time is the median of the per-round
    differences."""
    make = lambda: gym.make("ParamAir3D-v0", beta_schedule="random", pursuer="random", dt=0.005, max_time=2.0)  # noqa: E731
    envs = {
        "raw": make(),
        "gradient": SafetyFilterWrapper(make(), vf, method="gradient"),
        "lookahead": SafetyFilterWrapper(make(), vf, method="lookahead"),
    }
    for env in envs.values():
        env.reset(seed=0)
        _round_seconds(env, 200)  # warm-up (the look-ahead measures its band on the first call)
    times = {name: [] for name in envs}
    per_round = max(1, steps // rounds)
    for _ in range(rounds):
        for name, env in envs.items():
            times[name].append(1e3 * _round_seconds(env, per_round))
    raw = np.array(times["raw"])
    return {
        "raw_step_ms": float(np.median(raw)),
        "filtered_step_ms": float(np.median(times["gradient"])),
        "added_ms": float(np.median(np.array(times["gradient"]) - raw)),
        "lookahead_step_ms": float(np.median(times["lookahead"])),
        "lookahead_added_ms": float(np.median(np.array(times["lookahead"]) - raw)),
    }


def network_flops_per_state(vf: ValueFunction) -> float:
    """Multiply-adds ×2 of one forward pass plus the input-gradient backward pass (≈ the same)."""
    network = vf.network
    widths = [network.input_dim] + [network.hidden_width] * network.hidden_layers + [1]
    forward = sum(2 * a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    return 2.0 * forward


def best_seconds(timers: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    """The fastest of ``rounds`` runs of each timer, the timers interleaved round by round, so that
    a change of load (or of a virtual machine's stolen time) during the run touches all alike."""
    for run in timers.values():
        run()
    best = dict.fromkeys(timers, np.inf)
    for _ in range(rounds):
        for key, run in timers.items():
            start = time.perf_counter()
            run()
            best[key] = min(best[key], time.perf_counter() - start)
    return best


def torch_inputs(vf: ValueFunction, states: np.ndarray, params: np.ndarray) -> tuple[torch.Tensor, ...]:
    """The float32 tensors (states, τ = T, β) the model's torch network takes, on its device."""
    on = {"dtype": torch.float32, "device": vf.device}
    tau = torch.full((len(states),), vf.horizon, **on)
    return torch.as_tensor(np.ascontiguousarray(states), **on), tau, torch.as_tensor(np.ascontiguousarray(params), **on)


@contextmanager
def one_chunk_thread():
    """The library's large batches on one thread: ``OMP_NUM_THREADS=1``, which the chunk pool
    reads at every batch (:func:`filters.model.chunk_pool.worker_count`), for the block."""
    saved = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if saved is None:
            del os.environ["OMP_NUM_THREADS"]
        else:
            os.environ["OMP_NUM_THREADS"] = saved


def batched_and_dense_rates(vf: ValueFunction, count: int = 65_536, rounds: int = 7) -> dict[str, float]:
    """States/s of value and gradient on ``count`` random states through the library's CPU path
    (the numpy copy, in chunks over threads) and through torch's hand-written pass (the CPU path
    before), and the FLOP/s of a dense float32 2048³ torch matmul (the machine's limit), all in
    the same interleaved rounds."""
    rng = np.random.default_rng(0)
    system = vf.system
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    dense_a, dense_b = torch.randn(2048, 2048), torch.randn(2048, 2048)

    def through_torch() -> None:
        with torch.inference_mode():
            vf.value_and_gradient_tensors(*torch_inputs(vf, states, params))

    def values_through_torch() -> None:
        with torch.inference_mode():
            for begin in range(0, count, CHUNK):
                vf.network(*torch_inputs(vf, states[begin : begin + CHUNK], params[begin : begin + CHUNK]))

    best = best_seconds(
        {
            "batched": lambda: vf.value_and_gradient(states, params),
            "torch": through_torch,
            "values": lambda: vf.value(states, params),
            "torch_values": values_through_torch,
            "dense": lambda: torch.mm(dense_a, dense_b),
        },
        rounds,
    )
    return {
        "states_per_s": count / best["batched"],
        "torch_states_per_s": count / best["torch"],
        "values_per_s": count / best["values"],
        "torch_values_per_s": count / best["torch_values"],
        "dense_flops": 2.0 * 2048**3 / best["dense"],
    }


def ppo_steps_per_second(filter_mode: str, timesteps: int) -> float:
    """PPO (4 envs, the evaluation's Air3D settings) steps/s with ``filter_mode``."""
    from filters.rl.train_agent import train

    with tempfile.TemporaryDirectory() as folder:
        summary = train(
            "air3d", "ppo", filter_mode, timesteps, folder, n_envs=4, progress=False, algo_kwargs={"n_steps": 256}
        )
    return summary["timesteps"] / summary["wall_clock_s"]


def measure(vf: ValueFunction, steps: int, ppo_steps: int) -> dict[str, float]:
    figures = step_times_ms(vf, steps)
    rates = batched_and_dense_rates(vf)
    rate = rates["states_per_s"]
    figures.update(
        states_per_s=rate,
        torch_states_per_s=rates["torch_states_per_s"],
        values_per_s=rates["values_per_s"],
        torch_values_per_s=rates["torch_values_per_s"],
        dense_gflops=rates["dense_flops"] / 1e9,
        network_gflops=rate * network_flops_per_state(vf) / 1e9,
    )
    figures["flop_share"] = figures["network_gflops"] / figures["dense_gflops"]
    figures["torch_flop_share"] = figures["flop_share"] * rates["torch_states_per_s"] / rate
    if ppo_steps:
        figures["ppo_none"] = ppo_steps_per_second("none", ppo_steps)
        figures["ppo_adaptive"] = ppo_steps_per_second("adaptive", ppo_steps)
        figures["ppo_ratio"] = figures["ppo_adaptive"] / figures["ppo_none"]
    return figures


def chunk_parts(vf: ValueFunction, rounds: int = 7) -> None:
    """One value+gradient chunk of the numpy path on one thread, part by part, and the ceiling of
    the FLOP share that its sines and cosines leave: the counted FLOPs at the dense rate per
    thread plus the transcendentals, with nothing else. The whole chunk is half of a two-chunk
    batch through the public query on one thread (:func:`one_chunk_thread`); the parts are the
    same operations on arrays of the chunk's shapes, built here from the network's public weights
    (the biases as a last row of each weight, the activations with a column of ones, as the chunk
    pass keeps them). The dense matmul is timed after the parts, not between them (torch's
    OpenMP threads spin for a while after each op)."""
    from filters.model.blas_threads import numpy_blas_limit
    from filters.model.numpy_chunks import GRADIENT_CHUNK as ROWS

    network, system = vf.numpy_network, vf.system
    rng = np.random.default_rng(0)
    states = rng.uniform(system.state_low, system.state_high, (2 * ROWS, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (2 * ROWS, system.beta_dim))
    tau = np.full(2 * ROWS, vf.horizon)
    dtype, n, width = network.dtype, system.state_dim, network.first_bias.shape[0]
    first_ext = np.ascontiguousarray(np.vstack([network.first_weight, network.first_bias]))
    hidden_ext = np.ascontiguousarray(np.vstack([network.hidden_weights[0], network.hidden_biases[0]]))
    chunk, chunk_params = states[:ROWS], params[:ROWS]
    features = np.zeros((ROWS, first_ext.shape[0]), dtype)  # [x, sin x, cos x, τ, β, 1]
    features[:, :n] = chunk
    for i in system.periodic_dims:
        features[:, n + i], features[:, 2 * n + i] = np.sin(chunk[:, i]), np.cos(chunk[:, i])
    features[:, 3 * n] = vf.horizon
    features[:, 3 * n + 1 : -1] = network.encode_params(chunk_params)
    features[:, -1] = 1.0
    hidden, work, cosine = (
        np.ones((ROWS, width + 1), dtype),
        np.empty((ROWS, width), dtype),
        np.empty((ROWS, width), dtype),
    )
    np.sin(rng.normal(0, 10, work.shape).astype(work.dtype), out=hidden[:, :-1])
    np.matmul(hidden, hidden_ext, out=work)
    layers = 1 + len(network.hidden_weights)
    dense_a, dense_b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    with numpy_blas_limit(), one_chunk_thread():
        best = best_seconds(
            {
                "two chunks": lambda: network.value_and_gradient(states, tau, params),
                "hidden matmul": lambda: np.matmul(hidden, hidden_ext, out=work),
                "first matmul": lambda: np.matmul(features, first_ext, out=work),
                "sine": lambda: np.sin(work, out=hidden[:, :-1]),
                "cosine": lambda: np.cos(work, out=cosine),
                "target gradient": lambda: network.target_and_gradient(chunk, chunk_params),
            },
            rounds,
        )
    best["chunk"] = best.pop("two chunks") / 2
    # apart: torch's OpenMP threads spin for a while after each op and would slow the next timer
    best.update(best_seconds({"dense": lambda: torch.mm(dense_a, dense_b)}, rounds))
    dense_per_thread = 2.0 * 2048**3 / best["dense"] / max(1, torch.get_num_threads())
    matmuls = 2 * (layers - 1) * best["hidden matmul"] + 2 * best["first matmul"]
    transcendentals = layers * (best["sine"] + best["cosine"])
    counted = ROWS * network_flops_per_state(vf) / dense_per_thread
    print(f"\none {ROWS:,}-state value+gradient chunk on one thread (ms):")
    print(f"  whole chunk {1e3 * best['chunk']:.2f}; matmuls {1e3 * matmuls:.2f}; {2 * layers} sine and cosine passes")
    print(f"  {1e3 * transcendentals:.2f}; target gradient {1e3 * best['target gradient']:.2f}")
    print(
        f"  its counted FLOPs at the dense rate per thread ({dense_per_thread / 1e9:.0f} GFLOP/s): {1e3 * counted:.2f}"
    )
    print(f"  share of the dense rate: this chunk {counted / best['chunk']:.0%}; with only the counted FLOPs at")
    print(f"  the dense rate and the transcendentals (the ceiling) {counted / (counted + transcendentals):.0%}")


def grid_solver_comparison(vf: ValueFunction, grid_shape: tuple[int, int, int]) -> None:
    axes = [
        np.linspace(-1, 1, grid_shape[0]),
        np.linspace(-1, 1, grid_shape[1]),
        np.linspace(-np.pi, np.pi, grid_shape[2], endpoint=False),
    ]
    grid_states = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    start = time.perf_counter()
    vf.value(grid_states, [-0.5])
    network_update = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(200):
        vf.value(grid_states[:1], [-0.5])
    single_query = (time.perf_counter() - start) / 200
    from filters.assurance.grid_solver import solve_brt_on_grid

    start = time.perf_counter()
    solve_brt_on_grid(vf.system, [-0.5], grid_shape, np.array([-1.5, -1.5, -np.pi]), np.array([1.5, 1.5, np.pi]))
    grid_update = time.perf_counter() - start
    print(f"\nupdating the assurance for a new beta ({grid_shape} grid):")
    print(f"  network, V at the current state {1e3 * single_query:.3f} ms; whole tube {network_update:.3f} s")
    print(f"  grid solver {grid_update:.1f} s: {grid_update / single_query:,.0f}x one query")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="air3d")
    parser.add_argument("--steps", type=int, default=5400, help="steps per env, over 9 interleaved rounds")
    parser.add_argument("--ppo-steps", type=int, default=4096, help="0 skips the PPO figures")
    parser.add_argument("--grid-solver", action="store_true")
    parser.add_argument("--chunk-parts", action="store_true", help="only the batched chunk, part by part")
    parser.add_argument("--grid", type=int, nargs=3, default=(61, 61, 32))
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="air3d")
    print(f"{os.cpu_count()} CPU cores; torch threads {torch.get_num_threads()}; torch {torch.__version__}")
    if args.chunk_parts:
        chunk_parts(vf)
        return
    results = {"idle": measure(vf, args.steps, args.ppo_steps)}
    with one_core_busy():
        results["one core busy"] = measure(vf, args.steps, args.ppo_steps)
    rows = [
        ("raw ParamAir3D-v0 step (ms)", "raw_step_ms", "{:.3f}"),
        ("the gradient filter in SafetyFilterWrapper (ms)", "filtered_step_ms", "{:.3f}"),
        ("the gradient filter adds (ms per step)", "added_ms", "{:.3f}"),
        ("the look-ahead filter (the default) in SafetyFilterWrapper (ms)", "lookahead_step_ms", "{:.3f}"),
        ("**the look-ahead filter (the default) adds (ms per step)**", "lookahead_added_ms", "{:.3f}"),
        ("batched value+gradient, 65,536 states (states/s)", "states_per_s", "{:,.0f}"),
        ("network FLOP rate (GFLOP/s)", "network_gflops", "{:.1f}"),
        ("dense float32 matmul, same run (GFLOP/s)", "dense_gflops", "{:.1f}"),
        ("**network / dense FLOP rate**", "flop_share", "{:.0%}"),
        ("through torch's hand-written pass instead (states/s)", "torch_states_per_s", "{:,.0f}"),
        ("torch's pass / dense FLOP rate", "torch_flop_share", "{:.0%}"),
        ("batched value alone, 65,536 states (states/s)", "values_per_s", "{:,.0f}"),
        ("batched value alone through torch (states/s)", "torch_values_per_s", "{:,.0f}"),
        ("PPO steps/s, no filter", "ppo_none", "{:.0f}"),
        ("PPO steps/s, adaptive filter", "ppo_adaptive", "{:.0f}"),
        ("**PPO under the filter / without**", "ppo_ratio", "{:.0%}"),
    ]
    print("\n| what | idle | one core busy |\n|---|---|---|")
    for label, key, fmt in rows:
        if key in results["idle"]:
            print(f"| {label} | {fmt.format(results['idle'][key])} | {fmt.format(results['one core busy'][key])} |")
    if args.grid_solver:
        grid_solver_comparison(vf, tuple(args.grid))


if __name__ == "__main__":
    main()
