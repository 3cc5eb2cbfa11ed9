"""Gymnasium environments for safe RL with parameter-conditioned reachable sets.

Importing the package registers ``ParamAir3D-v0``, ``ParamRocketLanding-v0``,
``ParamHumanRobot-v0`` and ``ParamThreeVehicle-v0``.
"""

from gymnasium.envs.registration import register

from safe_envs.systems import get_system

register(id="ParamAir3D-v0", entry_point="safe_envs.envs.air3d:ParamAir3DEnv")
register(id="ParamRocketLanding-v0", entry_point="safe_envs.envs.rocket_landing:ParamRocketLandingEnv")
register(id="ParamHumanRobot-v0", entry_point="safe_envs.envs.human_robot:ParamHumanRobotEnv")
register(id="ParamThreeVehicle-v0", entry_point="safe_envs.envs.three_vehicle:ParamThreeVehicleEnv")

__all__ = ["get_system"]
