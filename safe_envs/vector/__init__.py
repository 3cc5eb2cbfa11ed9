"""Native vector envs: N sub-envs of a scenario stepped as arrays (``gym.make_vec``'s
``vectorization_mode="vector_entry_point"``); :mod:`safe_envs.vector.base` explains how they
follow the single envs.

The scenario modules are imported on first use (``gym.make_vec`` loads them by name).
"""

from safe_envs.vector.base import ParamVectorEnv

__all__ = ["ParamVectorEnv"]
