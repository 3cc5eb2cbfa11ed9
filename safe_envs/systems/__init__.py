"""System descriptions shared by the environments, the trainer, the filter and the grid solver."""

from __future__ import annotations

from safe_envs.systems.air3d import Air3D
from safe_envs.systems.base import ControlAffineSystem
from safe_envs.systems.human_robot import HumanFRT
from safe_envs.systems.rocket_landing import RocketLanding
from safe_envs.systems.sets import Ball, Box, HeadingArc, InputSet, wrap_angle
from safe_envs.systems.three_vehicle import ThreeVehicle

SYSTEMS: dict[str, type[ControlAffineSystem]] = {
    cls.name: cls for cls in (Air3D, RocketLanding, HumanFRT, ThreeVehicle)
}


def get_system(name: str) -> ControlAffineSystem:
    """The description of a scenario by name (``air3d``, ``rocket_landing``, ``human_robot``, ``three_vehicle``)."""
    try:
        return SYSTEMS[name]()
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {sorted(SYSTEMS)}") from None


__all__ = [
    "SYSTEMS",
    "Air3D",
    "Ball",
    "Box",
    "ControlAffineSystem",
    "HeadingArc",
    "HumanFRT",
    "InputSet",
    "RocketLanding",
    "ThreeVehicle",
    "get_system",
    "wrap_angle",
]
