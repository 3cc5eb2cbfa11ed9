"""The starts of the robot falsifier: reset options of the env, drawn per start index.

- ``"crossing"`` (:class:`StartDistribution`): the env's default crossing, the robot and the human
  at the env's own starts (2.3 m apart) plus noise, so the human has to walk to the robot before
  it can chase it, and the robot is on its way to its goal by then;
- ``"near"`` (:class:`NearStarts`): the robot close to the human, in any pose:

  - the human at a fixed point (by default (−0.5, 0), on its way to its goal at (1.8, 0));
  - the robot at a distance U[``distance_low``, ``distance_high``] (0.6–1.5 m) from it, at a
    bearing U[0, 2π) round it, with a heading U[−π, π); a draw that puts the robot less than
    ``margin`` inside the workspace [−2, 2]² is drawn again (rejection: the draw is uniform over
    the part of the annulus that lies inside), so no episode starts out of bounds;
  - the initial belief U[``belief_low``, ``belief_high``] (0.5–0.99).

Every draw comes from a generator keyed by (seed, set, the start's index) alone (set 1 for the
crossing, 3 for the near starts), so a start is the same in any chunk and on any backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from safe_envs.envs.human_robot import WORKSPACE

__all__ = ["START_SETS", "NearStarts", "StartDistribution"]

#: how many draws a start may take before its annulus is declared outside the workspace
MAX_DRAWS = 1000


@dataclass(frozen=True)
class StartDistribution:
    """Where episodes start: the env's reset options, drawn per start index.

    The robot at the env's ``robot_start`` plus uniform noise of ±``robot_noise`` (x, y, θ), the human
    at ``human_start`` plus ±``human_noise`` (the env's own reset noise, by default), and the initial
    belief uniform in [``belief_low``, ``belief_high``] (the env's default start is b = 0.9)."""

    #: the name the falsifier's command line and records use
    name: ClassVar[str] = "crossing"

    robot_noise: tuple[float, float, float] = (0.1, 0.1, 0.15)
    human_noise: float = 0.05
    belief_low: float = 0.5
    belief_high: float = 0.99

    def draw(self, indices: np.ndarray, seed: int, env: Any) -> dict[str, np.ndarray]:
        """The options of the starts ``indices`` (M,): robot (M, 3), human (M, 2), belief (M,); each
        start's draw comes from a generator keyed by (seed, index) alone."""
        robot, human, belief = [], [], []
        for index in np.asarray(indices, dtype=np.int64):
            rng = np.random.default_rng([seed, 1, int(index)])
            noise = np.asarray(self.robot_noise)
            robot.append(np.asarray(env.robot_start) + rng.uniform(-noise, noise))
            human.append(np.asarray(env.human_start) + rng.uniform(-self.human_noise, self.human_noise, 2))
            belief.append(rng.uniform(self.belief_low, self.belief_high))
        return {"robot": np.array(robot), "human": np.array(human), "belief": np.array(belief)}

    def describe(self) -> str:
        """The start set in words, as the certificate records it."""
        x, y, theta = self.robot_noise
        return (
            f"the env's default crossing: robot at robot_start + U(±{x:g} m, ±{y:g} m, ±{theta:g} rad), human at "
            f"human_start + U(±{self.human_noise:g} m)², initial belief U[{self.belief_low:g}, {self.belief_high:g}]"
        )


@dataclass(frozen=True)
class NearStarts:
    """The robot 0.6–1.5 m from the human, at any bearing and heading (see the module docstring)."""

    #: the name the falsifier's command line and records use
    name: ClassVar[str] = "near"

    human: tuple[float, float] = (-0.5, 0.0)
    distance_low: float = 0.6
    distance_high: float = 1.5
    belief_low: float = 0.5
    belief_high: float = 0.99
    #: how far (m) inside the workspace's edge the robot starts, at least
    margin: float = 0.05

    def __post_init__(self) -> None:
        human = tuple(float(v) for v in self.human)
        object.__setattr__(self, "human", human)
        if len(human) != 2 or not all(math.isfinite(v) and abs(v) <= WORKSPACE for v in human):
            raise ValueError(f"human must be a point (x, y) in the workspace [-2, 2]², got {self.human!r}")
        if not 0 < self.distance_low <= self.distance_high:
            raise ValueError(
                f"the distances must satisfy 0 < distance_low <= distance_high, got {self.distance_low}, "
                f"{self.distance_high}"
            )
        if not 0 <= self.belief_low <= self.belief_high <= 1:
            raise ValueError(
                f"the beliefs must satisfy 0 <= belief_low <= belief_high <= 1, got {self.belief_low}, "
                f"{self.belief_high}"
            )
        if not 0 <= self.margin < WORKSPACE:
            raise ValueError(f"margin must lie in [0, {WORKSPACE:g}), got {self.margin}")

    def draw(self, indices: np.ndarray, seed: int, env: Any = None) -> dict[str, np.ndarray]:
        """The options of the starts ``indices`` (M,): robot (M, 3), human (M, 2), belief (M,).
        ``env`` is not read (the crossing starts read the env's default starts)."""
        robot, belief = [], []
        limit = WORKSPACE - self.margin
        for index in np.asarray(indices, dtype=np.int64):
            rng = np.random.default_rng([seed, 3, int(index)])
            for _ in range(MAX_DRAWS):
                distance = rng.uniform(self.distance_low, self.distance_high)
                bearing = rng.uniform(0.0, 2 * math.pi)
                heading = rng.uniform(-math.pi, math.pi)
                position = np.asarray(self.human) + distance * np.array([math.cos(bearing), math.sin(bearing)])
                if np.all(np.abs(position) <= limit):
                    break
            else:
                raise ValueError(f"{self.describe()}: no robot position inside the workspace in {MAX_DRAWS} draws")
            robot.append([*position, heading])
            belief.append(rng.uniform(self.belief_low, self.belief_high))
        human = np.tile(np.asarray(self.human, dtype=np.float64), (len(robot), 1))
        return {"robot": np.array(robot).reshape(-1, 3), "human": human, "belief": np.array(belief)}

    def describe(self) -> str:
        """The start set in words, as the certificate records it."""
        x, y = self.human
        return (
            f"near the human: human at ({x:g}, {y:g}), robot at distance U[{self.distance_low:g}, "
            f"{self.distance_high:g}] m from it, bearing U[0, 2π), heading U[−π, π), redrawn unless at least "
            f"{self.margin:g} m inside the workspace [−{WORKSPACE:g}, {WORKSPACE:g}]²; initial belief "
            f"U[{self.belief_low:g}, {self.belief_high:g}]"
        )


#: the start sets by name: the env's default crossing, and the robot near the human
START_SETS = {"crossing": StartDistribution, "near": NearStarts}
