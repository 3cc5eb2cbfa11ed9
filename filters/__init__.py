"""Parameter-conditioned value functions and the safety filter built on them."""

from filters.safety_filter import SafetyFilterWrapper
from filters.value_function import ValueFunction, load_value_function

__all__ = ["SafetyFilterWrapper", "ValueFunction", "load_value_function"]
