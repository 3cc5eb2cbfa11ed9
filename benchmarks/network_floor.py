"""How much of a command's time the value network takes, and the least time its queries could take here.

    python benchmarks/network_floor.py -- -m filters.assurance.verify human_robot --adversary falsifier \\
        --epsilon 0.01 --failure-probability 0.001
    python benchmarks/network_floor.py -- benchmarks/falsify.py --scenarios human_robot --vary-beta \\
        --certified-moves-only --starts 600

Runs the Python module (``-m NAME``) or script given after ``--`` in this process, with every
top-level query of a numpy value network counted: states per kind (V alone, V and ∇V) and the
wall-clock spent inside the queries. Then, in the same run, it measures the network's best batched
rates on this machine (65,536 random states, the library's chunks over all cores, the fastest of
interleaved rounds, as ``benchmarks/filter_cost.py`` measures them) and prints the floor: the
counted states at those rates. No schedule of the same queries can take less on this machine, so a
target below the floor needs fewer queries or a cheaper network, not faster code around them.

A query made from inside another (a time-marched model's terminal network) is counted once, at the
outer call. Serial backends only: queries in Ray workers or other processes are not seen.
"""

from __future__ import annotations

import argparse
import runpy
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file (python benchmarks/NAME.py): the repository root, for benchmarks.*
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.vector_throughput import batched_rates
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.value_function import load_value_function

#: the query kinds counted, by the NumpyValueNetwork method that answers them
KINDS = ("value", "value_and_gradient")


class QueryCounter:
    """Counts the states and the seconds of the outermost numpy-network queries, per network and kind."""

    def __init__(self) -> None:
        self.states: dict[tuple[str, str], int] = defaultdict(int)
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.networks: dict[str, NumpyValueNetwork] = {}
        self._depth = 0
        self._originals = {kind: getattr(NumpyValueNetwork, kind) for kind in KINDS}

    def wrap(self, kind: str) -> Callable[..., Any]:
        query = getattr(NumpyValueNetwork, kind)

        def counted(network: NumpyValueNetwork, states: Any, *args: Any, **kwargs: Any) -> Any:
            if self._depth:
                return query(network, states, *args, **kwargs)
            self._depth += 1
            start = time.perf_counter()
            try:
                return query(network, states, *args, **kwargs)
            finally:
                self._depth -= 1
                name = network.system.name
                self.networks.setdefault(name, network)
                self.states[name, kind] += len(states)
                self.seconds[name, kind] += time.perf_counter() - start

        return counted

    def install(self) -> None:
        for kind in KINDS:
            setattr(NumpyValueNetwork, kind, self.wrap(kind))

    def remove(self) -> None:
        """The queries as they were: the rates measured afterwards are not counted."""
        for kind, query in self._originals.items():
            setattr(NumpyValueNetwork, kind, query)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", nargs=argparse.REMAINDER, help="after --: -m MODULE [ARGS] or SCRIPT [ARGS]")
    command = parser.parse_args().command
    command = command[1:] if command[:1] == ["--"] else command
    if not command or command == ["-m"]:
        parser.error("give the command to run after --: -m MODULE [ARGS] or SCRIPT [ARGS]")
    counter = QueryCounter()
    counter.install()
    start = time.perf_counter()
    if command[0] == "-m":
        sys.argv = [command[1], *command[2:]]
        run = lambda: runpy.run_module(command[1], run_name="__main__", alter_sys=True)  # noqa: E731
    else:
        sys.argv = command
        run = lambda: runpy.run_path(command[0], run_name="__main__")  # noqa: E731
    try:
        run()
    except SystemExit as stop:
        if stop.code not in (None, 0):
            raise
    finally:
        counter.remove()
    wall = time.perf_counter() - start
    print(f"\ncommand: {' '.join(command)}\nwall-clock {wall:,.1f} s")
    print("| model | query | states | seconds in the queries | best batched rate here (states/s) | floor (s) |")
    print("|---|---|---|---|---|---|")
    floor = inside = 0.0
    for name in sorted(counter.networks):
        rates = batched_rates(load_value_function(name))
        for kind in KINDS:
            count = counter.states.get((name, kind), 0)
            if not count:
                continue
            seconds = counter.seconds[name, kind]
            inside += seconds
            floor += count / rates[kind]
            print(f"| {name} | {kind} | {count:,} | {seconds:,.1f} | {rates[kind]:,.0f} | {count / rates[kind]:,.1f} |")
    print(
        f"\nin the network's queries {inside:,.1f} s of {wall:,.1f} s ({inside / wall:.0%}); "
        f"the same states at the best batched rates: {floor:,.1f} s (the floor on this machine)"
    )


if __name__ == "__main__":
    main()
