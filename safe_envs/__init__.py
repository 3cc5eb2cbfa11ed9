"""Gymnasium environments for safe RL with parameter-conditioned reachable sets.

Importing the package registers the four scenarios (their specs and their Gymnasium ids
``ParamAir3D-v0``, ``ParamRocketLanding-v0``, ``ParamHumanRobot-v0``, ``ParamThreeVehicle-v0``)
in the scenario registry; :func:`register_scenario` adds a user's own.
"""

from safe_envs.core import ParamEnv, SafetyInterfaceMixin
from safe_envs.envs import air3d, human_robot, rocket_landing, three_vehicle  # noqa: F401  (registration)
from safe_envs.opponents import Opponent, ValueFunctionOpponent
from safe_envs.scenarios import (
    ScenarioSpec,
    get_scenario,
    get_system,
    is_scenario,
    register_scenario,
    scenario_names,
    unregister_scenario,
)

__all__ = [
    "Opponent",
    "ParamEnv",
    "SafetyInterfaceMixin",
    "ScenarioSpec",
    "ValueFunctionOpponent",
    "get_scenario",
    "get_system",
    "is_scenario",
    "register_scenario",
    "scenario_names",
    "unregister_scenario",
]
