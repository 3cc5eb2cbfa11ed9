"""Arguments of the three-vehicle env that take more than a conversion: the start rule (the
pursuer's initial heading along the evaders' lanes) and the ``"radii_jump"`` schedule's jump.

Most of the starts the shipped model calls unsafe have the pursuer heading north or south, at one
evader's lane; ``pursuer_heading_spread`` < π keeps its heading within that much of east or west
(``ParamThreeVehicle-v1``: π/6), with the same random draws as the uniform heading of ``-v0``.
"""

from __future__ import annotations

import math
from typing import Any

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
