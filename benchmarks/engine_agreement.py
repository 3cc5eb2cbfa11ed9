"""The falsifier on the engine against the stand-in closed loop it replaced, on the same starts.

Until the engine (:mod:`filters.assurance.engine`), the falsifier stepped its own loop
(``ClosedLoop`` with the stand-in env cores ``_Core`` and ``_CoreBatch``). This script loads that
loop, and the falsifier modules that drove it, from git (``--old-commit``) into modules of their
own, and runs both on the same starts with the working tree's filter and models:

    .venv/bin/python benchmarks/engine_agreement.py --starts 1000 [--old-commit a1039a6] [--json out.json]

(``--repo``: the git repository to read the old commit from, for a copy of the tree outside it.)

Per case it prints the violations of each with their 95 % Wilson intervals, how many worst-case
outcomes are the same bits, the largest outcome difference, and the seconds each took. The cases:
the three scenarios on their own vector envs (air3d against disturbances, rocket_landing against
pad schedules, three_vehicle against the pursuer and the radii), and a system with changed
constants and the human's FRT, which run on the generic env built from their descriptions.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch

from filters import load_value_function
from filters.assurance.falsify import falsify
from filters.assurance.sampling import sample_accepted
from filters.assurance.statistics import wilson_interval
from safe_envs.systems.air3d import Air3D

ROOT = Path(__file__).resolve().parents[1]
#: the old loop's modules, in import order (each may import the ones before it)
OLD_MODULES = ("simulator", "falsify_plan", "falsify_chunk", "falsify")


def load_old_falsify(commit: str, repo: Path = ROOT) -> Any:
    """``falsify`` as it was at ``commit`` of the git repository ``repo``, on its own copies of the
    loop's modules."""
    loaded: dict[str, types.ModuleType] = {}
    for name in OLD_MODULES:
        path = f"filters/assurance/{name}.py"
        source = subprocess.run(
            ["git", "show", f"{commit}:{path}"], cwd=repo, check=True, capture_output=True, text=True
        ).stdout
        for earlier in loaded:
            source = source.replace(f"filters.assurance.{earlier} import", f"old_loop.{earlier} import")
        module = types.ModuleType(f"old_loop.{name}")
        module.__file__ = f"{commit}:{path}"
        sys.modules[module.__name__] = module
        exec(compile(source, module.__file__, "exec"), module.__dict__)
        loaded[name] = module
    return loaded["falsify"].falsify


def cases() -> list[tuple[str, Any, dict[str, Any]]]:
    """(name, value function, falsify's arguments but the starts) of each case."""
    names = ("air3d", "rocket_landing", "three_vehicle", "human_robot")
    air3d, rocket, three, human = (load_value_function(name) for name in names)
    changed = copy.copy(air3d)
    changed.system = Air3D(pursuer_turn_rate=0.8)  # not the registered system: the generic env
    search = {"samples": 4, "rounds": 2, "segments": 4, "seed": 7}
    moves = {"vary_beta": True, "certified_moves_only": True}
    return [
        ("air3d", air3d, {"horizon_s": 0.5, "dt": 0.01, **search}),
        ("rocket_landing (β schedules)", rocket, {"horizon_s": 0.25, "dt": 0.01, "vary_beta": True, **search}),
        ("three_vehicle (β schedules)", three, {"horizon_s": 0.2, "dt": 0.02, "vary_beta": True, **search}),
        ("air3d, changed constants (generic env)", changed, {"horizon_s": 0.5, "dt": 0.01, **search}),
        ("human FRT, certified β moves (generic env)", human, {"horizon_s": 0.5, "dt": 0.01, **moves, **search}),
    ]


def compare(name: str, vf: Any, kwargs: dict[str, Any], count: int, old_falsify: Any) -> dict[str, Any]:
    """Old and new on ``count`` starts the filter accepts; their figures side by side."""
    level = vf.certified_level if vf.system.problem == "avoid" else -vf.certified_level
    starts, params = sample_accepted(vf, count, level, np.random.default_rng(11), as_filtered=True)
    row: dict[str, Any] = {"case": name, "starts": len(starts)}
    results = {}
    for label, run in (("old", old_falsify), ("new", falsify)):
        begin = time.perf_counter()
        results[label] = run(vf, starts, params, **kwargs)
        row[f"{label}_seconds"] = round(time.perf_counter() - begin, 1)
    for label, result in results.items():
        violations = int(result.violations)
        row[f"{label}_violations"] = violations
        row[f"{label}_interval"] = [round(bound, 4) for bound in wilson_interval(violations, len(starts))]
    old, new = results["old"].outcome, results["new"].outcome
    row["same_bits"] = int(np.sum(old == new))
    row["max_outcome_difference"] = float(np.max(np.abs(old - new)))
    row["same_failed"] = int(np.sum(results["old"].failed == results["new"].failed))
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=1000)
    parser.add_argument("--old-commit", default="a1039a6", help="the commit of the stand-in loop")
    parser.add_argument("--repo", type=Path, default=ROOT, help="the git repository to read the old commit from")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    old_falsify = load_old_falsify(args.old_commit, args.repo)
    rows = []
    for name, vf, kwargs in cases():
        row = compare(name, vf, kwargs, args.starts, old_falsify)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
