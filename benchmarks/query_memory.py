"""Memory of one large value-function query: bounded by the chunked evaluation, whatever N is.

    python benchmarks/query_memory.py [--states 2000000] [--model air3d]

Prints the resident memory before the query (inputs allocated) and the process's peak during
``vf.gradient`` on N random states.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from filters import load_value_function


def resident_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--states", type=int, default=2_000_000)
    parser.add_argument("--model", default="air3d")
    args = parser.parse_args()
    vf = load_value_function(args.model)
    system = vf.system
    rng = np.random.default_rng(0)
    states = rng.uniform(system.state_low, system.state_high, (args.states, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (args.states, system.beta_dim))
    vf.gradient(states[:1000], params[:1000])
    before = resident_mb()
    start = time.perf_counter()
    gradient = vf.gradient(states, params)
    elapsed = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"{args.states:,} states of {vf.scenario}: resident {before:.0f} MB before (inputs in), peak {peak:.0f} MB "
        f"during vf.gradient: +{peak - before:.0f} MB, of which the result is {gradient.nbytes / 1e6:.0f} MB "
        f"({elapsed:.0f} s)"
    )


if __name__ == "__main__":
    main()
