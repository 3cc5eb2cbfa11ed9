"""Parameter-conditioned value functions and the safety filter built on them.

The subpackages, from the bottom up: ``model`` (the value function), ``training`` (learning it),
``guard`` (the safety filter), ``viz`` (figures), ``rl`` (agents under the filter), ``demos``, and
``assurance`` (rollouts, the falsifier, certificates, grid agreement, evaluation) on top.
"""

from filters import _legacy
from filters.guard.config import FilterConfig
from filters.guard.safety_filter import SafetyFilter, SafetyFilterWrapper
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.query_options import QueryOptions
from filters.model.value_function import ValueFunction, load_value_function

__all__ = [
    "FilterConfig",
    "QueryOptions",
    "SafetyFilter",
    "SafetyFilterVectorWrapper",
    "SafetyFilterWrapper",
    "ValueFunction",
    "load_value_function",
]


def __getattr__(name: str):
    """The 0.1 module names read off the package (``filters.verify``): the new module, with a
    DeprecationWarning (:mod:`filters._legacy`)."""
    return _legacy.package_attribute(name)
