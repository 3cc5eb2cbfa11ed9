"""The inputs the falsifier searches over: unit coordinates of an input set, and the actuator box.

A candidate disturbance lives in unit coordinates z ∈ [0, 1]^k and is mapped onto the input set
at the current (x, β) at every step, so a state- or β-dependent set is respected throughout.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from safe_envs.envs.system_env import actuator_box
from safe_envs.systems.base import ControlAffineSystem
from safe_envs.systems.sets import Ball, Box, InputSet

__all__ = ["UnitMap", "action_box"]


class UnitMap:
    """Maps unit coordinates z ∈ [0, 1]^dim onto an input set at (x, β), and back.

    Box: low + z (high − low). Ball: centre + radius · v / max(1, ‖v‖) with v = 2z − 1 (the
    square's corners land on the circle, so extremes are reachable).
    """

    def __init__(self, input_set: InputSet, name: str):
        if not isinstance(input_set, (Box, Ball)):
            raise NotImplementedError(f"falsify searches over box and ball {name} sets, not {type(input_set).__name__}")
        self.set = input_set
        self.dim = int(input_set.dim)

    def to_set(self, unit: np.ndarray, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The inputs (..., dim) at unit coordinates ``unit`` (..., dim)."""
        if isinstance(self.set, Box):
            low = np.asarray(self.set.low(states, params), dtype=np.float64)
            high = np.asarray(self.set.high(states, params), dtype=np.float64)
            return low + unit * (high - low)
        center = np.asarray(self.set.center_at(states, params, unit), dtype=np.float64)
        radius = np.asarray(self.set.radius(states, params), dtype=np.float64)
        offset = 2.0 * unit - 1.0
        return center + radius * offset / np.maximum(1.0, np.linalg.norm(offset, axis=-1, keepdims=True))

    def to_unit(self, values: np.ndarray, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The unit coordinates (..., dim) of inputs ``values`` (..., dim), clipped to [0, 1]."""
        if isinstance(self.set, Box):
            low = np.asarray(self.set.low(states, params), dtype=np.float64)
            high = np.asarray(self.set.high(states, params), dtype=np.float64)
            width = high - low
            return np.clip(np.where(width > 0, (values - low) / np.where(width > 0, width, 1.0), 0.5), 0.0, 1.0)
        center = np.asarray(self.set.center_at(states, params, values), dtype=np.float64)
        radius = np.asarray(self.set.radius(states, params), dtype=np.float64)
        return np.clip(((values - center) / np.where(radius > 0, radius, 1.0) + 1.0) / 2.0, 0.0, 1.0)


def action_box(system: ControlAffineSystem) -> gym.spaces.Box:
    """The actuator box: the control set's extent over the parameter box (as the envs' action spaces)."""
    return actuator_box(system)
