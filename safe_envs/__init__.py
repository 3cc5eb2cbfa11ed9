"""Gymnasium environments for safe RL with parameter-conditioned reachable sets."""

from safe_envs.systems import get_system

__all__ = ["get_system"]
