"""The safety filter's names in one module, as they were before it was split into one job per file.

``from filters.guard.safety_filter import SafetyFilter`` (and the 0.1 name ``filters.safety_filter``)
keep working; the code lives in:

- :mod:`filters.guard.decision`: :class:`SafetyFilter`, the decision itself;
- :mod:`filters.guard.wrapper`: :class:`SafetyFilterWrapper`, the Gymnasium wrapper, and
  :class:`FilterSettingsView`;
- :mod:`filters.guard.rows`: :class:`EnvRows`, :class:`CoreRows` and :func:`shared_horizon`, what a
  decision reads of the envs;
- :mod:`filters.guard.model_warnings`: the warnings about a model's records, given when a filter
  is bound to an env;
- :mod:`filters.guard.config` and :mod:`filters.guard.convention`: the settings and the margin's
  convention (:data:`DEFAULT_MARGIN`, :func:`default_threshold`).
"""

from __future__ import annotations

from filters.guard.config import FilterConfig
from filters.guard.convention import DEFAULT_MARGIN, default_threshold
from filters.guard.decision import SafetyFilter
from filters.guard.rows import CoreRows, EnvRows, shared_horizon
from filters.guard.wrapper import FilterSettingsView, SafetyFilterWrapper

__all__ = [
    "DEFAULT_MARGIN",
    "CoreRows",
    "EnvRows",
    "FilterConfig",
    "FilterSettingsView",
    "SafetyFilter",
    "SafetyFilterWrapper",
    "default_threshold",
    "shared_horizon",
]
