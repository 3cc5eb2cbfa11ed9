"""Agreement of the Air3D model with the hj_reachability grid solver, per β: the library's
command, under its former name, with the grid solves cached under ``benchmarks/.cache``.

    python benchmarks/air3d_grid_agreement.py [--model trained_models/air3d] [--write]
    python benchmarks/air3d_grid_agreement.py --backend ray [--address auto] [--workers 5]

is ``python -m filters.assurance.grid_agreement air3d --cache benchmarks/.cache`` with the same
options (:mod:`filters.assurance.grid_agreement`, whose docstring says what it compares and
writes: ``validation.grid`` and ``grid_slices.npz``); a ``--cache`` given here replaces the default.
"""

from __future__ import annotations

import sys
from pathlib import Path

from filters.assurance.grid_agreement import main

CACHE = Path(__file__).resolve().parent / ".cache"

if __name__ == "__main__":
    main(["air3d", "--cache", str(CACHE), *sys.argv[1:]])
