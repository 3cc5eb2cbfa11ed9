"""Sampled human paths of the human–robot scenario: where its human can walk, found by something the
FRT model did not compute.

The human starts anywhere in the initial disc round its position (radius r0, uniform in area) and
walks at speed v_H with a heading inside the arc the model admits, ``goal_heading(p) + s · w(b)``
with s ∈ [−1, 1], re-centred on the goal at every point (as the dynamics say), Euler at ``dt``.
Every position a path visits by τ is one the human can reach by τ: the tube must hold it. How s
moves along a path is the *steering*:

- :class:`RandomStretches` (the path tolerance's, :mod:`filters.assurance.path_tolerance`): a
  third of the paths hold s piecewise constant over random stretches (every step redraws it with
  probability ``redraw``), a third hold an edge of the arc (±1), a third its centre;
- :class:`Switched` (the check of the grid truth, :mod:`filters.assurance.grid_agreement`): a
  third hold an edge or the centre throughout, the others redraw s every ``every_s`` seconds.

Both reach the tube's front and flanks (the held edges) and its inside (the rest).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = ["RandomStretches", "Steering", "Switched", "sample_human_paths"]


class Steering(Protocol):
    """How the arc fraction s ∈ [−1, 1] of each path moves: :meth:`start` draws what the paths
    keep (after their start positions) and returns the s of each step, called once per step in
    order."""

    def start(self, rng: np.random.Generator, shape: tuple[int, ...], dt: float) -> Callable[[int], np.ndarray]: ...


@dataclass(frozen=True)
class RandomStretches:
    """A third of the paths hold s over random stretches (each step redraws it, uniform in
    [−1, 1], with probability ``redraw``; s = 0 until the first redraw), a third hold an arc edge
    (±1, drawn per path) and a third the centre (s = 0)."""

    redraw: float = 0.1

    def start(self, rng: np.random.Generator, shape: tuple[int, ...], dt: float) -> Callable[[int], np.ndarray]:
        kind = rng.integers(0, 3, shape)  # 0: random stretches, 1: held at an edge, 2: centre
        side = rng.choice([-1.0, 1.0], shape)
        fraction = np.where(kind == 1, side, 0.0)
        stretches = kind == 0

        def at(step: int) -> np.ndarray:
            nonlocal fraction
            redrawn = stretches & (rng.uniform(0, 1, shape) < self.redraw)
            fraction = np.where(redrawn, rng.uniform(-1, 1, shape), fraction)
            return fraction

        return at


@dataclass(frozen=True)
class Switched:
    """A third of the paths (drawn per path) hold an arc edge or its centre (s ∈ {−1, 0, 1})
    throughout; the others draw s uniform in [−1, 1] every ``every_s`` seconds, from the first step."""

    every_s: float = 0.1

    def start(self, rng: np.random.Generator, shape: tuple[int, ...], dt: float) -> Callable[[int], np.ndarray]:
        fixed = rng.choice([-1.0, 0.0, 1.0], shape)
        held = rng.uniform(0, 1, shape) < 1 / 3
        between = max(1, round(self.every_s / dt))
        fraction = fixed

        def at(step: int) -> np.ndarray:
            nonlocal fraction
            if step % between == 0:
                fraction = np.where(held, fixed, rng.uniform(-1, 1, shape))
            return fraction

        return at


def sample_human_paths(
    system: Any,
    params: Any,
    paths: int,
    horizon: float,
    rng: np.random.Generator,
    dt: float = 0.01,
    steering: Steering | None = None,
    record_every: int = 1,
    include_start: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (cases, paths, records, 2) of ``paths`` sampled human paths for each β of
    ``params`` (cases, 3) (human x, human y, belief), and the times of the records (records,).

    ``system`` is the human–robot system (:class:`safe_envs.systems.human_robot.HumanFRT`):
    its initial radius, speed, goal heading and arc half-width. The paths walk ``round(horizon /
    dt)`` Euler steps under ``steering`` (default :class:`RandomStretches`); a position is recorded
    after every ``record_every``-th step (and the start position first, at time 0, with
    ``include_start``). The draws from ``rng``: the start angles and radii, then the steering's.
    """
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise ValueError(f"record_every must be an integer ≥ 1, got {record_every!r}")
    params = np.asarray(params, dtype=np.float64).reshape(-1, 3)
    steering = RandomStretches() if steering is None else steering
    cases, shape = len(params), (len(params), int(paths))
    steps = int(round(horizon / dt))
    position = np.broadcast_to(params[:, None, :2], (*shape, 2)).copy()
    angle = rng.uniform(-np.pi, np.pi, shape)  # anywhere in the initial disc
    radius = system.initial_radius * np.sqrt(rng.uniform(0, 1, shape))
    position += radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    width = np.asarray(system.heading_half_width(params, params), dtype=np.float64).reshape(cases, 1)
    fraction_at = steering.start(rng, shape, dt)
    times = dt * np.arange(1, steps + 1)
    recorded = np.arange(steps)[record_every - 1 :: record_every]
    times = times[recorded]
    if include_start:
        times = np.concatenate([[0.0], times])
    out = np.empty((*shape, len(times), 2))
    slot = 0
    if include_start:
        out[:, :, 0], slot = position, 1
    for step in range(steps):
        heading = system.goal_heading(position) + fraction_at(step) * width
        position = position + dt * system.speed * np.stack([np.cos(heading), np.sin(heading)], -1)
        if (step + 1) % record_every == 0:
            out[:, :, slot] = position
            slot += 1
    return out, times
