"""What one value-and-gradient query costs for small batches: torch as is, torch on one thread, numpy.

    python benchmarks/small_batch_cost.py [--model air3d] [--sizes 1 4 16 64 256 1024] [--seconds 0.2]

A filter query of a single state costs ~0.3 ms with torch on an idle 2-core machine but several
ms when another process keeps a core busy: torch splits the tiny matmuls over its OpenMP pool
and waits for a thread that is not scheduled. This measures, per batch size N and per call,

  (a) ``ValueFunction.value_and_gradient`` through torch (its default thread count; the library
      now sends every CPU query through numpy, so this forces the torch path it took before),
  (b) the same with ``torch.set_num_threads(1)`` set before and restored after each call,
  (c) ``NumpyValueNetwork.value_and_gradient`` (float64 numpy, analytic backpropagation),
  (d) the same with the network arithmetic in float32 (``from_network(..., dtype=np.float32)``),

once on an idle machine and once while a second process this script starts spins on one core,
in the same run, on fresh random batches (states, β and τ uniform in the model's ranges). It
then reports the crossover of each numpy variant: the batch sizes up to which it beats both
torch paths in both conditions. The torch paths include ValueFunction's input checks and tensor conversions, since
that is what a filter call pays; the numpy path takes float64 arrays as they are.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from filters import load_value_function
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.value_function import ValueFunction

TORCH_METHODS = ("torch", "torch 1 thread")
NUMPY_METHODS = ("numpy", "numpy float32")
METHODS = TORCH_METHODS + NUMPY_METHODS
BATCHES_PER_SIZE = 16  # distinct random batches cycled through, so no single state is tuned for


def seconds_per_call(call: Callable[[int], object], batches: int, budget: float, minimum: int = 5) -> float:
    """Mean seconds per call over at least ``minimum`` calls and about ``budget`` seconds."""
    call(0)  # warm-up
    count, start = 0, time.perf_counter()
    while True:
        call(count % batches)
        count += 1
        elapsed = time.perf_counter() - start
        if count >= minimum and elapsed >= budget:
            return elapsed / count


def measure(
    vf,
    numpy_network: NumpyValueNetwork,
    numpy_network32: NumpyValueNetwork,
    sizes: list[int],
    budget: float,
    repeats: int,
    seed: int,
):
    """{(N, method): median seconds per call} over ``repeats`` interleaved rounds."""
    system = vf.system
    through_torch = ValueFunction(vf.network, vf.metadata, "cpu")
    through_torch.numpy_network = None  # the torch path, with the same input checks
    rng = np.random.default_rng(seed)
    data = {}
    for size in sizes:
        data[size] = [
            (
                rng.uniform(system.state_low, system.state_high, (size, system.state_dim)),
                rng.uniform(system.beta_low, system.beta_high, (size, system.beta_dim)),
                float(rng.uniform(0.0, system.horizon)),
            )
            for _ in range(BATCHES_PER_SIZE)
        ]

    def calls(size: int) -> dict[str, Callable[[int], object]]:
        batches = data[size]
        taus = [np.full(size, tau) for _, _, tau in batches]

        def torch_as_is(i: int):
            states, params, tau = batches[i]
            return through_torch.value_and_gradient(states, params, horizon=tau)

        def torch_one_thread(i: int):
            states, params, tau = batches[i]
            previous = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                return through_torch.value_and_gradient(states, params, horizon=tau)
            finally:
                torch.set_num_threads(previous)

        def numpy_path(i: int):
            states, params, _ = batches[i]
            return numpy_network.value_and_gradient(states, taus[i], params)

        def numpy_float32(i: int):
            states, params, _ = batches[i]
            return numpy_network32.value_and_gradient(states, taus[i], params)

        return dict(zip(METHODS, (torch_as_is, torch_one_thread, numpy_path, numpy_float32), strict=True))

    samples: dict[tuple[int, str], list[float]] = {}
    for _ in range(repeats):
        for size in sizes:
            for method, call in calls(size).items():
                samples.setdefault((size, method), []).append(seconds_per_call(call, BATCHES_PER_SIZE, budget))
    return {key: statistics.median(values) for key, values in samples.items()}


def best_torch(table: dict, size: int) -> float:
    """The faster of the two torch paths at batch size N."""
    return min(table[(size, method)] for method in TORCH_METHODS)


def crossover(results: dict[str, dict], sizes: list[int], method: str) -> tuple[int | None, int | None]:
    """(largest N up to which ``method`` beats both torch paths in every condition, first N where not)."""
    best_until = None
    for size in sizes:
        wins = all(table[(size, method)] < best_torch(table, size) for table in results.values())
        if not wins:
            return best_until, size
        best_until = size
    return best_until, None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="air3d", help="scenario name or model folder")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024])
    parser.add_argument("--seconds", type=float, default=0.2, help="time per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds; the median is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    vf = load_value_function(args.model)
    numpy_network = NumpyValueNetwork.from_network(vf.network)
    numpy_network32 = NumpyValueNetwork.from_network(vf.network, dtype=np.float32)
    print(
        f"model {vf.scenario}: {numpy_network!r}; torch {torch.__version__} with {torch.get_num_threads()} "
        f"threads, numpy {np.__version__}, {os.cpu_count()} CPUs"
    )
    results: dict[str, dict] = {}
    print("load average before the idle rounds: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    results["idle"] = measure(vf, numpy_network, numpy_network32, args.sizes, args.seconds, args.repeats, args.seed)
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)  # let it reach the loop
        print("load average before the busy rounds: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
        results["one core busy"] = measure(
            vf, numpy_network, numpy_network32, args.sizes, args.seconds, args.repeats, args.seed
        )
    finally:
        spinner.kill()
        spinner.wait()

    for condition, table in results.items():
        print(f"\n{condition}: ms per value_and_gradient call (µs per state), median of {args.repeats} rounds")
        print(f"{'N':>6} | " + " | ".join(f"{method:>22}" for method in METHODS))
        for size in args.sizes:
            cells = [f"{table[(size, m)] * 1e3:>9.4f} ({table[(size, m)] * 1e6 / size:>9.2f})" for m in METHODS]
            print(f"{size:>6} | " + " | ".join(cells))

    for method in NUMPY_METHODS:
        best_until, first_loss = crossover(results, args.sizes, method)
        if best_until is None:
            verdict = f"not the fastest even at N = {args.sizes[0]}"
        elif first_loss is None:
            verdict = f"the fastest at every measured N (up to {best_until}), idle and with one core busy"
        else:
            verdict = (
                f"the fastest for N <= {best_until}, idle and with one core busy; "
                f"at N = {first_loss} a torch path is faster in at least one condition"
            )
        print(f"\ncrossover, {method}: {verdict}")
        for condition, table in results.items():
            losses = [size for size in args.sizes if table[(size, method)] >= best_torch(table, size)]
            print(f"  {condition}: loses to the faster torch path at N in {losses or 'none'}")


if __name__ == "__main__":
    main()
