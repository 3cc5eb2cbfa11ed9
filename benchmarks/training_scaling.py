"""Training throughput by process and thread layout, idle and with one core busy, in the same run.

    python benchmarks/training_scaling.py [--scenario air3d] [--steps 100] [--repeats 1] [--pin]

Runs ``train_filter.py SCENARIO --steps N`` (the scenario's own recipe otherwise: Air3D's is
3 × 128 units and a batch of 8192) as

  (a) one process at the default settings (no ``--threads``: all cores but one, see
      ``filters.training.trainer.default_threads``),
  (b) one process, torch on 2 threads (``--threads 2``),
  (c) one process, torch on 1 thread (``--threads 1``),
  (d) torchrun, 2 ranks of 1 thread each (``--nproc_per_node=2 … --threads 1``, gloo),

each once on the machine as it is and once while a second process this script starts spins on
one core (``while True: pass``, pinned to core 0 with ``--pin``, else where the scheduler puts
it), and prints the samples/s each run reports (global batch × steps over its training time, so
start-up is not counted) and the fraction kept under load. torch's intra-op pool splits every
operation over its threads and waits for the slowest; with a core taken that thread is often
descheduled. Two single-threaded ranks only meet once a step, in the gradient ``all_reduce``.

The "idle" rows are only as idle as the machine: the load average before each run is printed
next to it, since other work on a shared machine counts against every row alike.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
LAYOUTS = {
    "1 process, default threads": (1, 0),
    "1 process x 2 threads": (1, 2),
    "1 process x 1 thread": (1, 1),
    "torchrun 2 ranks x 1 thread": (2, 1),
}
CONDITIONS = ("idle", "one core busy")
RATE = re.compile(r"([\d,]+) samples/s")


def samples_per_second(scenario: str, steps: int, ranks: int, threads: int, folder: Path) -> float:
    """The samples/s that one training run of ``ranks`` processes of ``threads`` threads reports
    (``threads`` 0: the trainer's default)."""
    options = [scenario, "--steps", str(steps), "--no-progress"]
    options += ["--threads", str(threads)] if threads else []
    options += ["--run-dir", str(folder / "run"), "--out", str(folder / "model")]
    script = str(REPO / "train_filter.py")
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    if ranks == 1:
        command = [sys.executable, script, *options]
    else:
        command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}"]
        command += [script, *options]
        env["OMP_NUM_THREADS"] = str(threads)
    done = subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True)
    found = RATE.findall(done.stdout)
    if done.returncode != 0 or not found:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return float(found[-1].replace(",", ""))


def spinner(pin: bool) -> subprocess.Popen:
    """A process that keeps one core busy (on core 0 when ``pin``)."""
    loop = "import os; os.sched_setaffinity(0, {0})\n" if pin else ""
    return subprocess.Popen([sys.executable, "-c", loop + "while True: pass"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=1, help="runs of each layout and condition (the best counts)")
    parser.add_argument("--pin", action="store_true", help="pin the busy loop to core 0")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a killed benchmark still stops its busy loop
    print(f"{os.cpu_count()} CPUs; {args.scenario}, {args.steps} steps of its recipe; busy loop pinned: {args.pin}")
    rates: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            for layout, (ranks, threads) in LAYOUTS.items():
                for condition in CONDITIONS:
                    folder = Path(scratch) / f"{len(rates)}_{repeat}"
                    folder.mkdir()
                    load = os.getloadavg()[0]
                    busy = spinner(args.pin) if condition != "idle" else None
                    try:
                        rate = samples_per_second(args.scenario, args.steps, ranks, threads, folder)
                    finally:
                        if busy is not None:
                            busy.kill()
                            busy.wait()
                    rates.setdefault((layout, condition), []).append(rate)
                    print(f"  {layout:<28} {condition:<14} {rate:>9,.0f} samples/s  (load average before: {load:.2f})")
    print()
    print(f"| layout | {' | '.join(CONDITIONS)} | kept under load |")
    print("|---|---|---|---|")
    for layout in LAYOUTS:
        idle, loaded = (max(rates[(layout, condition)]) for condition in CONDITIONS)
        print(f"| {layout} | {idle:,.0f} | {loaded:,.0f} | {100 * loaded / idle:.0f} % |")


if __name__ == "__main__":
    main()
