"""System descriptions shared by the environments, the trainer, the filter and the grid solver.

A scenario's system is found by name through the scenario registry: ``safe_envs.get_system``.
"""

from __future__ import annotations

from safe_envs.systems.air3d import Air3D
from safe_envs.systems.base import ControlAffineSystem
from safe_envs.systems.human_robot import HumanFRT
from safe_envs.systems.rocket_landing import RocketLanding
from safe_envs.systems.sets import Ball, Box, HeadingArc, InputSet, wrap_angle
from safe_envs.systems.three_vehicle import ThreeVehicle

__all__ = [
    "Air3D",
    "Ball",
    "Box",
    "ControlAffineSystem",
    "HeadingArc",
    "HumanFRT",
    "InputSet",
    "RocketLanding",
    "ThreeVehicle",
    "wrap_angle",
]
