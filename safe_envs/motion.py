"""The agent's own motion, where the tube describes something else.

In the human–robot env the value function is the *human's* forward reachable tube: it says where
the human may be at each time, and nothing of how the robot moves. A filter that keeps the robot
out of that tube must predict the robot's own path, which is what a :class:`MotionModel` does:
from the agent's state and a sequence of actions held for one env step each, the safety states
(here the robot's positions) after every step, batched over envs and candidate sequences.

An env that declares ``motion_model`` (and ``motion_state()``) gets the safety filter's trajectory
check (``method="trajectory"``, its default there). The model also names the candidates that check
tries: first actions (``action_levels``) and the motions that may follow (``continuations``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DubinsMotion", "MotionModel"]


class MotionModel:
    """Predicts where held actions take the safety state; see the module docstring."""

    #: the env's step (s): each action of a sequence is held this long
    dt: float
    #: an upper bound on the safety state's speed (units per second), for the filter's skip test
    max_speed: float

    @property
    def action_levels(self) -> np.ndarray:
        """Candidate first actions, shape (G, action_dim)."""
        raise NotImplementedError

    def continuations(self, steps: int) -> np.ndarray:
        """Candidate motions after the first step, shape (P, steps, action_dim)."""
        raise NotImplementedError

    def predict(self, motion_states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Safety states after each step, (N, K, S, n), from agent states (N, d) and actions (N, K, S, a)
        (or (1, K, S, a): the same sequences for every agent)."""
        raise NotImplementedError


@dataclass(frozen=True)
class DubinsMotion(MotionModel):
    """A Dubins car (ẋ, ẏ, θ̇) = (v cos θ, v sin θ, u), |u| ≤ u_max, stepped as the env steps it
    (Euler: the position moves along the heading held at the start of the step, then the heading
    turns), so that a predicted path is the path the env will take for the same actions.

    Candidates: ``levels`` turn rates evenly spaced over [−u_max, u_max] as first actions; as
    continuations, each of those held, and a hard turn either way (±u_max) for a quarter and for half
    of the remaining steps, then straight on.
    """

    speed: float
    max_turn_rate: float
    dt: float
    levels: int = 9

    @property
    def max_speed(self) -> float:
        return self.speed

    @property
    def action_levels(self) -> np.ndarray:
        return np.linspace(-self.max_turn_rate, self.max_turn_rate, self.levels)[:, None]

    def continuations(self, steps: int) -> np.ndarray:
        held = np.repeat(self.action_levels[:, None, :], steps, axis=1)
        turns = []
        for length in sorted({max(1, steps // 4), max(1, steps // 2)}):
            for sign in (-1.0, 1.0):
                turn = np.zeros((steps, 1))
                turn[:length] = sign * self.max_turn_rate
                turns.append(turn)
        return np.concatenate([held, np.stack(turns)]) if steps else held

    def predict(self, motion_states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        poses = np.asarray(motion_states, dtype=np.float64)
        # np.minimum(np.maximum(·)) is np.clip without its wrapper's cost
        turn = np.minimum(
            np.maximum(np.asarray(actions, dtype=np.float64)[..., 0], -self.max_turn_rate), self.max_turn_rate
        )
        # heading at the start of each step: θ0, θ0 + dt u0, θ0 + dt (u0 + u1), ...
        start = poses[:, 2][:, None, None]
        headings = start + self.dt * np.concatenate(
            [np.zeros_like(turn[..., :1]), np.cumsum(turn, axis=-1)[..., :-1]], -1
        )
        step = self.dt * self.speed
        x = poses[:, 0][:, None, None] + np.cumsum(step * np.cos(headings), axis=-1)
        y = poses[:, 1][:, None, None] + np.cumsum(step * np.sin(headings), axis=-1)
        return np.stack([x, y], axis=-1)
