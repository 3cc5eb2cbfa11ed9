"""What a demo episode records, and the loop that runs one."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

MODES = ("none", "nominal", "adaptive")
COLORS = {"none": "0.6", "nominal": "#d62728", "adaptive": "#1f77b4"}


@dataclass
class Rollout:
    """What one demo episode recorded: the info dict of every step (reset included)."""

    mode: str
    infos: list[dict] = field(default_factory=list)

    def record(self, info: dict) -> None:
        self.infos.append(info)

    def series(self, key: str) -> np.ndarray:
        """One info entry over the episode, stacked."""
        return np.array([info[key] for info in self.infos])

    @property
    def time(self) -> np.ndarray:
        return self.series("time")

    @property
    def distance(self) -> np.ndarray:
        return self.series("distance")

    @property
    def min_distance(self) -> float:
        return float(np.min(self.distance))

    @property
    def filter_active(self) -> np.ndarray:
        return np.array([bool(info.get("filter_active", False)) for info in self.infos])

    def flag(self, key: str) -> bool:
        """Whether the boolean info entry ``key`` was ever set."""
        return any(bool(info.get(key, False)) for info in self.infos)

    @property
    def collided(self) -> bool:
        return self.flag("collision")


def run_episode(env: gym.Env, policy: Callable[[gym.Env, np.ndarray], np.ndarray], mode: str, **reset) -> Rollout:
    """Run ``policy(env, observation)`` until the episode ends, recording every info."""
    rollout = Rollout(mode)
    observation, info = env.reset(**reset)
    rollout.record(info)
    while True:
        observation, _, terminated, truncated, info = env.step(policy(env, observation))
        rollout.record(info)
        if terminated or truncated:
            break
    env.close()
    return rollout
