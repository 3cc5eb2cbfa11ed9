"""Train a parameter-conditioned value function: ``python train_filter.py SCENARIO [options]``.

Examples::

    python train_filter.py air3d                      # the shipped Air3D recipe, into runs/air3d/model
    python train_filter.py air3d --resume             # continue after an interruption
    python train_filter.py air3d --out trained_models/air3d --overwrite   # replace the shipped model
    python train_filter.py rocket_landing --device cuda --steps 100000
    python train_filter.py my_scenario --plugin my_module   # a scenario registered by my_module
    torchrun --standalone --nproc_per_node=2 train_filter.py air3d --threads 1   # data-parallel, 2 ranks
"""

import sys

from filters.training import main

if __name__ == "__main__":
    sys.exit(main())
