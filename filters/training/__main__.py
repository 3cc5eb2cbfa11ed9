"""``python -m filters.training``: train one value function (the same as ``train_filter.py``)."""

from filters.training.trainer import main

raise SystemExit(main())
