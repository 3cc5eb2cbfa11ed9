"""The falsifier on Ray against the serial run, in the same run: speed-ups and the scaling law.

    python benchmarks/ray_scaling.py [--starts 512] [--chunk-rows 2048] [--samples 16] [--rounds 2]

Air3D's falsifier (CEM, random policy under the default filter, one horizon) from certified starts,
three times with the same chunks, so with the same answer (checked, bit for bit):

1. serial: this process, with its default threads (the network's chunk threads use every core);
2. Ray, 1 worker: a local cluster of 1 CPU, a single-threaded worker;
3. Ray, 2 workers: a local cluster of 2 CPUs.

Each cluster is started, and its workers have loaded the model, before its run is timed (the
start-up is printed apart). Printed: the wall-clock of each run, the speed-ups (targets: 2 Ray
workers ≥ 1.7× one; 2 Ray workers ≥ 0.9× serial), and the terms of the scaling law

    T(W) ≈ ⌈chunks / W⌉ · t_chunk + chunks · overhead

with t_chunk the 1-worker time per chunk, ``overhead`` the driver's cost per chunk (measured by
mapping a no-op over many chunks on the 2-worker cluster) and the bytes that move per chunk (its
arguments and its result, pickled as Ray sends them; the model's files go once per worker).
The machine may be shared: the wall-clock figures are only as steady as its load (printed). The
CPU seconds each run used (the driver's threads; the workers' processes) are printed beside them:
they hold under load, and on W idle cores a run takes about its CPU seconds / W.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from typing import Any

import numpy as np

from filters import load_value_function
from filters.assurance.backend import ModelFiles, RayBackend, SerialBackend
from filters.assurance.falsify import falsify
from filters.assurance.sampling import sample_accepted
from filters.guard.convention import default_threshold


def _pid_after_a_pause(vf: Any, shared: Any, chunk: Any) -> int:
    """A warm-up chunk: the worker has imported the library and loaded the model; it pauses so that
    the next warm-up chunk goes to another worker."""
    time.sleep(1.0)
    return os.getpid()


def _nothing(vf: Any, shared: Any, chunk: Any) -> int:
    return chunk


class _Measured:
    """A backend that records the pickled size of every chunk's arguments and result as it maps."""

    def __init__(self, backend: Any):
        self.backend, self.name = backend, backend.name
        self.sent: list[int] = []
        self.returned: list[int] = []

    def map(self, function, vf, shared, chunks, **options):
        from ray import cloudpickle

        self.sent += [len(cloudpickle.dumps(chunk)) for chunk in chunks]
        results = self.backend.map(function, vf, shared, chunks, **options)
        self.returned += [len(cloudpickle.dumps(result)) for result in results]
        return results

    def close(self) -> None:
        self.backend.close()


def _warm_cluster(workers: int, vf: Any) -> tuple[RayBackend, list[int], float]:
    """A local cluster of ``workers`` CPUs whose every worker has loaded the model, the workers'
    process ids, and its start-up time."""
    begin = time.perf_counter()
    backend = RayBackend(num_cpus=workers)
    pids = sorted(set(backend.map(_pid_after_a_pause, vf, None, list(range(workers)))))
    if len(pids) != workers:
        print(f"  (warm-up reached {len(pids)} of {workers} workers)")
    return backend, pids, time.perf_counter() - begin


def _cpu_seconds(pids: list[int]) -> float:
    """User + system CPU seconds of these processes so far (NaN without psutil or for a process gone)."""
    try:
        import psutil
    except ImportError:
        return float("nan")
    try:
        return sum(sum(psutil.Process(pid).cpu_times()[:2]) for pid in pids)
    except psutil.Error:  # a worker was replaced
        return float("nan")


def _same(first: Any, second: Any) -> bool:
    arrays = ("outcome", "failed", "disturbances", "worst_by_round", "model_adversary_outcome")
    return all(np.array_equal(getattr(first, name), getattr(second, name), equal_nan=True) for name in arrays)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--starts", type=int, default=512, help="certified Air3D starts")
    parser.add_argument("--chunk-rows", type=int, default=2048, help="rollouts per chunk (starts × samples)")
    parser.add_argument("--samples", type=int, default=16, help="candidate sequences per start and round")
    parser.add_argument(
        "--rounds", "--iterations", type=int, default=2, help="CEM rounds (--iterations: its former name)"
    )
    parser.add_argument("--overhead-chunks", type=int, default=200, help="no-op chunks that time the overhead")
    args = parser.parse_args(argv)
    for name in ("starts", "chunk_rows", "samples", "rounds", "overhead_chunks"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")

    vf = load_value_function("air3d")
    starts, params = sample_accepted(vf, args.starts, default_threshold(vf), np.random.default_rng(0), as_filtered=True)
    settings = {"horizon_s": vf.horizon, "dt": 0.01, "policy": "random", "samples": args.samples}
    settings |= {"rounds": args.rounds, "chunk_rows": args.chunk_rows}
    print(
        f"Air3D falsifier: {args.starts} starts, {args.samples} sequences x {args.rounds} rounds, "
        f"{args.chunk_rows} rollouts a chunk; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start"
    )

    begin, cpu = time.perf_counter(), time.process_time()
    serial = falsify(vf, starts, params, backend=SerialBackend(), **settings)
    serial_seconds, serial_cpu = time.perf_counter() - begin, time.process_time() - cpu
    print(f"serial (default threads): {serial_seconds:.1f} s, {serial_cpu:.1f} CPU s")

    timings, results, cpus = {}, {}, {}
    for workers in (1, 2):
        backend, pids, startup = _warm_cluster(workers, vf)
        measured = _Measured(backend)
        try:
            begin, cpu = time.perf_counter(), _cpu_seconds(pids)
            results[workers] = falsify(vf, starts, params, backend=measured, **settings)
            timings[workers] = time.perf_counter() - begin
            cpus[workers] = _cpu_seconds(pids) - cpu
            print(
                f"Ray, {workers} worker(s): {timings[workers]:.1f} s, {cpus[workers]:.1f} CPU s in the workers "
                f"(cluster start and warm-up {startup:.0f} s apart)"
            )
            if workers == 2:
                begin = time.perf_counter()
                backend.map(_nothing, vf, None, list(range(args.overhead_chunks)))
                overhead = (time.perf_counter() - begin) / args.overhead_chunks
        finally:
            backend.close()
    chunks = len(measured.sent)

    identical = all(_same(serial, result) for result in results.values())
    print(f"results identical to the serial run: {'yes' if identical else 'NO'}")
    print()
    print("| speed-up | measured | target |")
    print("|---|---|---|")
    print(f"| 2 Ray workers vs 1 | {timings[1] / timings[2]:.2f}x | ≥ 1.7x |")
    print(f"| 2 Ray workers vs serial | {serial_seconds / timings[2]:.2f}x | ≥ 0.9x |")
    print(f"| 1 Ray worker vs serial | {serial_seconds / timings[1]:.2f}x | – |")
    print()
    t_chunk, cpu_chunk = timings[1] / chunks, cpus[1] / chunks
    files = ModelFiles.of(vf)
    model_bytes = len(files.weights) + len(files.metadata)
    predicted = math.ceil(chunks / 2) * t_chunk + chunks * overhead
    print("scaling law T(W) ≈ ⌈chunks / W⌉ · t_chunk + chunks · overhead:")
    print(
        f"  chunks = {chunks}, t_chunk = {t_chunk:.2f} s (1 worker; {cpu_chunk:.2f} CPU s), "
        f"overhead = {1000 * overhead:.1f} ms per chunk"
    )
    print(f"  predicted T(2) = {predicted:.1f} s, measured {timings[2]:.1f} s")
    print(
        f"  bytes per chunk: {np.mean(measured.sent) / 1024:.1f} kB sent (starts, β, indices), "
        f"{np.mean(measured.returned) / 1024:.1f} kB returned (worst case per start, its inputs); "
        f"the model's files, {model_bytes / 1024:.0f} kB, once per worker"
    )
    print(f"load average at the end: {os.getloadavg()[0]:.2f} (the machine may be shared with other work)")


if __name__ == "__main__":
    main()
