"""Agreement of the human–robot FRT model with a 2D grid solve per parameter value: the library's
command, under its former name.

    python benchmarks/human_robot_grid_agreement.py [--model human_robot] [--grid 201] [--write]
    python benchmarks/human_robot_grid_agreement.py --random-cases 20 [--seed 0] [--grid 301]
    python benchmarks/human_robot_grid_agreement.py --random-cases 20 --backend ray [--address auto]

is ``python -m filters.assurance.grid_agreement human_robot`` with the same options
(:mod:`filters.assurance.grid_agreement`, whose docstring says what it compares and writes:
``validation.grid``); this script only calls it, so that the commands of the dated reports still run.
"""

from __future__ import annotations

import sys

from filters.assurance.grid_agreement import main

if __name__ == "__main__":
    main(["human_robot", *sys.argv[1:]])
