"""The tolerance of the human–robot trajectory check: the library's command, under its former name.

    python benchmarks/human_robot_path_tolerance.py [--cases 512] [--paths 64] [--seed 0] [--write]

is ``python -m filters.assurance.path_tolerance human_robot`` with the same options
(:mod:`filters.assurance.path_tolerance`, which measures the tolerance against sampled human
paths and writes ``validation.path_tolerance``); this script only calls it, so that the commands
of the dated reports still run.
"""

from __future__ import annotations

import sys

from filters.assurance.path_tolerance import main

if __name__ == "__main__":
    main(["human_robot", *sys.argv[1:]])
