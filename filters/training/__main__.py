"""``python -m filters.training``: train one value function (the same as ``train_filter.py``)."""

from filters.training.cli import main

raise SystemExit(main())
