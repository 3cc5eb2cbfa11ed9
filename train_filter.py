"""Train a parameter-conditioned value function: ``python train_filter.py SCENARIO [options]``.

Examples::

    python train_filter.py air3d                      # the shipped Air3D model's recipe
    python train_filter.py air3d --resume             # continue after an interruption
    python train_filter.py rocket_landing --device cuda --steps 100000
"""

import sys

from filters.training import main

if __name__ == "__main__":
    sys.exit(main())
