"""Arguments of the three-vehicle env that take more than a conversion: the start rules (the
pursuer's initial heading along the evaders' lanes, the cars' clearance after the radii jump) and
the ``"radii_jump"`` schedule's jump.

Most of the starts the shipped model calls unsafe have the pursuer heading north or south, at one
evader's lane; ``pursuer_heading_spread`` < π keeps its heading within that much of east or west
(``ParamThreeVehicle-v1``: π/6), with the same random draws as the uniform heading of ``-v0``.

``start_clearance`` keeps the starts a radii jump can leave beyond recovery out: every pair of
cars, each driving straight on at its speed, must stay farther apart than the pair's radius
after the jump plus the clearance for the whole tube horizon (:func:`straight_line_clearance`).
It is the env's own geometry (no value function): over the starts of ``-v1``'s box the shipped
model's V at the jumped radii follows this closest approach with a correlation of 0.9.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_envs.systems.sets import wrap_angle


def lane_spread_argument(spread: float) -> float:
    """``pursuer_heading_spread`` in (0, π] (π: any heading); ValueError otherwise."""
    spread = float(spread)
    if not 0 < spread <= math.pi:
        raise ValueError(f"pursuer_heading_spread must lie in (0, π], got {spread!r}")
    return spread


def along_the_lanes(heading: float, spread: float) -> float:
    """A uniform heading in [−π, π) mapped uniformly onto east ± ``spread`` and west ± ``spread``
    (the evaders' lanes run east–west); ``spread`` = π leaves it as it is."""
    if spread >= math.pi:
        return heading
    base = 0.0 if abs(heading) < math.pi / 2 else math.pi
    return float(wrap_angle(base + wrap_angle(heading - base) * spread / (math.pi / 2)))


def radii_jump_argument(jump: tuple[float, float], system: Any) -> tuple[float, float]:
    """``radii_jump`` = (time s ≥ 0, β after the jump within the system's β bounds); ValueError otherwise."""
    time, value = (float(x) for x in jump)
    low, high = float(min(system.beta_low)), float(max(system.beta_high))
    if not (time >= 0 and low <= value <= high):
        raise ValueError(f"radii_jump must be (time ≥ 0, β in [{low:g}, {high:g}]), got {jump!r}")
    return time, value


def start_clearance_argument(clearance: float | None) -> float | None:
    """``start_clearance`` (m, finite; None: no rule); ValueError otherwise."""
    if clearance is None:
        return None
    clearance = float(clearance)
    if not math.isfinite(clearance):
        raise ValueError(f"start_clearance must be finite or None, got {clearance!r}")
    return clearance


def straight_line_clearance(state: np.ndarray, radii: np.ndarray, speed: float, horizon: float) -> float:
    """The smallest, over the three pairs (e1e2, e1p, e2p), of the pair's closest approach within
    ``horizon`` s when every car of the 9-vector ``state`` drives straight on at ``speed``, minus
    the pair's radius in ``radii`` (3,): negative where some pair would come within its radius."""
    poses = np.asarray(state, dtype=np.float64).reshape(3, 3)
    velocities = speed * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
    first, second = np.array([0, 0, 1]), np.array([1, 2, 2])
    offset = poses[first, :2] - poses[second, :2]
    closing = velocities[first] - velocities[second]
    rate = np.maximum(np.sum(closing * closing, axis=1), 1e-12)
    when = np.clip(-np.sum(offset * closing, axis=1) / rate, 0.0, horizon)
    closest = np.hypot(*(offset + closing * when[:, None]).T)
    return float(np.min(closest - np.asarray(radii, dtype=np.float64)))
