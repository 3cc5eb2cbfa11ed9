"""The paper's demos, reproduced with the shipped models: one module per scenario.

    python -m filters.demos {air3d,human_robot,rocket_landing,three_vehicle} [--out PNG]

- Air3D "engine failure" (:mod:`filters.demos.air3d`): the evader heads north under a safety
  filter while its turn-rate bound drops from 5 to 2.5 rad/s between t0 = 0.0025 s and
  t1 = 0.25 s. The adaptive filter queries the value function at the current β and escapes;
  the nominal one keeps assuming β = 1 and is caught.
- Human–robot "detour" (:mod:`filters.demos.human_robot`): the human walks round an obstacle
  the robot does not model, the belief in the confident model drops, the FRT widens and the
  adaptive robot swerves; the robot whose filter keeps b = 1 comes too close. Run over 40
  random walks of the human.
- Rocket "drifting pad" (:mod:`filters.demos.rocket_landing`): the reach controller u* lands on
  a pad that slides 20 m during the descent when it queries the current pad position, and
  misses when it keeps the nominal one.
- Three vehicles (:mod:`filters.demos.three_vehicle`): BRT slices over the pursuer's position
  for several collision radii β.

A scenario names its demo in its :class:`safe_envs.ScenarioSpec` (``demo="module:function"``).
"""

from filters.demos.air3d import AIR3D_DEMO_START, AIR3D_FAILURE, air3d_demo_figure, run_air3d_engine_failure
from filters.demos.human_robot import human_robot_demo, human_robot_demo_figure, run_human_robot_detour
from filters.demos.recording import MODES, Rollout, run_episode
from filters.demos.rocket_landing import ROCKET_DEMO_START, ROCKET_REFERENCE_START, run_rocket_drift
from filters.demos.three_vehicle import THREE_VEHICLE_BETAS, three_vehicle_demo_figure, three_vehicle_slices

__all__ = [
    "AIR3D_DEMO_START",
    "AIR3D_FAILURE",
    "MODES",
    "ROCKET_DEMO_START",
    "ROCKET_REFERENCE_START",
    "THREE_VEHICLE_BETAS",
    "Rollout",
    "air3d_demo_figure",
    "human_robot_demo",
    "human_robot_demo_figure",
    "run_air3d_engine_failure",
    "run_episode",
    "run_human_robot_detour",
    "run_rocket_drift",
    "three_vehicle_demo_figure",
    "three_vehicle_slices",
]
