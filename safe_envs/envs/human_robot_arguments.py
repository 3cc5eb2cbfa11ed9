"""The arguments of the human–robot env that take more than a conversion: the walker (with its
deprecated name ``pursuer``), the robot's task policy and the schedule of the human's true
concentration κ(t)."""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np

from safe_envs.envs.human_robot_steering import ROBOT_POLICIES
from safe_envs.envs.human_robot_walker import WALKERS, distracted_concentration


def robot_policy_argument(robot_policy: str) -> str:
    """The env's ``robot_policy`` (how the scenario's task policy steers); ValueError otherwise."""
    if robot_policy not in ROBOT_POLICIES:
        raise ValueError(f"robot_policy must be one of {ROBOT_POLICIES}, got {robot_policy!r}")
    return robot_policy


def walker_argument(walker: str | None, pursuer: str | None) -> str | None:
    """The env's walker from its ``walker=`` and deprecated ``pursuer=`` arguments (warns on the
    latter); ValueError for an unknown walker, TypeError for both."""
    if pursuer is not None:
        warnings.warn(
            "ParamHumanRobotEnv(pursuer=...) is deprecated: pass walker=... (how the human walks)",
            DeprecationWarning,
            stacklevel=3,  # the caller of ParamHumanRobotEnv(...)
        )
        if walker is not None:
            raise TypeError("pass walker=... only (pursuer=... is its deprecated name)")
        if pursuer not in WALKERS:
            raise ValueError(f"pursuer must be one of {WALKERS}, got {pursuer!r}")
        walker = pursuer
    if walker not in WALKERS:
        raise ValueError(f"walker must be one of {WALKERS}, got {walker!r}")
    return walker


def concentration_bounds(system: Any, nominal: float) -> dict[str, Any]:
    """The keywords of ``ParamEnv._make_schedule`` for the human's κ(t): bounds [κ_low, κ_high] of
    ``system`` widened to the ``nominal`` κ, and the named ``"distracted"`` schedule (κ_low for a while)."""
    erratic = system.confidence_low
    return {
        "low": np.array([min(erratic, nominal)]),
        "high": np.array([max(system.confidence_high, nominal)]),
        "nominal": np.array([nominal]),
        "named": {"distracted": functools.partial(distracted_concentration, nominal=nominal, erratic=erratic)},
    }
