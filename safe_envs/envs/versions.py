"""The defaults of the envs' ``-v1`` ids: the same env classes (and native vector envs) as ``-v0``,
registered with other keyword arguments, chosen so that the filters' comparison shows.

Each ``-v0`` id keeps its defaults, for reproducibility. In every ``-v1``:

- the task policy knows nothing of safety (the human–robot robot turns straight for its goal);
- most episodes start where a filter can act, by a rule of the env's own geometry (the env never
  imports a filter or a model): the Air3D pursuer at least 0.5 m away, the rocket low over the
  pad's side, the three-vehicle pursuer heading along the evaders' lanes and, driving straight,
  passing every car 0.1 m beyond the radii the jump gives them;
- β changes in a way the nominal filter cannot see: Air3D's random β, whose turn-rate drops wait
  until the pursuer is far enough for the evader to recover (``recoverable_drops``), the human
  who leaves the prediction for a while (it starts in the robot's way,
  heads for the robot for 1 s once it is just outside the widest tube the filter queries, as
  nearly as the arc the model admits at the current belief allows, its belief drops, then it
  walks on to its goal), the pad that slides away early, radius jumps
  that leave the cars recoverable.

``ScenarioSpec.env_versions`` registers them; :meth:`safe_envs.ScenarioSpec.version_overrides`
turns one into the env overrides of an evaluation.
"""

from __future__ import annotations

import math
from typing import Any

from safe_envs.envs.human_robot_walker import V1_SIDESTEP_RANGE, V1_SIDESTEP_TIME

__all__ = ["V1_DEFAULTS"]

#: scenario name → the keyword arguments that ``-v1`` registers as its defaults
V1_DEFAULTS: dict[str, dict[str, Any]] = {
    "air3d": {
        "dt": 0.005,
        "max_time": 2.0,
        "beta_schedule": "random",
        "start_radii": (0.5, 1.0),
        "recoverable_drops": True,
    },
    "rocket_landing": {
        "beta_schedule": "drift",
        "drift_time": 0.25,
        "start_low": (0.0, 25.0, -0.1, -5.0, -10.0, -0.2),
        "start_high": (30.0, 40.0, 0.1, 5.0, 0.0, 0.2),
    },
    "human_robot": {
        "robot_policy": "goal_seeking",
        "walker": "sidestep",
        "sidestep_time": V1_SIDESTEP_TIME,
        "sidestep_range": V1_SIDESTEP_RANGE,
        "human_start": (-1.0, 0.0),
        "max_time": 10.0,
        "sidestep_within_arc": True,
    },
    "three_vehicle": {
        "pursuer_heading_spread": math.pi / 6,
        "beta_schedule": "radii_jump",
        "radii_jump": (0.1, 0.75),
        "start_clearance": 0.1,
    },
}
