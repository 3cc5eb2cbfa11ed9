"""Parameter-conditioned value functions and the safety filter built on them."""

from filters.value_function import ValueFunction, load_value_function

__all__ = ["ValueFunction", "load_value_function"]
