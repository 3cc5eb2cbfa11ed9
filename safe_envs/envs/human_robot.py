"""Human–robot interaction: a Dubins robot crosses the path of a walking human.

The robot predicts the human with the parameter-conditioned forward reachable tube (FRT) of
:class:`~safe_envs.systems.human_robot.HumanFRT`, conditioned on the human's current position
and on the robot's belief b = P(κ_high) that the human walks confidently to its goal. The
human also steers round an obstacle that the robot's model does not know; the detour cannot be
explained by the confident hypothesis, the belief drops and the FRT widens (the paper's demo).

How the human walks is :mod:`safe_envs.envs.human_robot_walker`; how the robot is steered (and
the scenario's task policies) is :mod:`safe_envs.envs.human_robot_steering`; the walker and κ
schedule arguments are read by :mod:`safe_envs.envs.human_robot_arguments`; the env draws itself
with :mod:`safe_envs.envs.human_robot_rendering`.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import ParamEnv
from safe_envs.envs.human_robot_arguments import concentration_bounds, robot_policy_argument, walker_argument
from safe_envs.envs.human_robot_rendering import draw_top_view
from safe_envs.envs.human_robot_steering import MAX_TURN_RATE, human_robot_task_policy, steer_towards
from safe_envs.envs.human_robot_steering import goal_seeking_action as goal_seeking_action  # re-exported
from safe_envs.envs.human_robot_walker import (
    COLLISION_RADIUS,
    DEFAULT_DT,
    DEFAULT_LOOKAHEAD,
    HUMAN_ARRIVAL_RADIUS,
    ROBOT_SPEED,
    SIDESTEP_RANGE,
    check_adversary_input,
    set_sidestep_options,
    walker_heading,
)
from safe_envs.envs.versions import V1_DEFAULTS
from safe_envs.motion import DubinsMotion
from safe_envs.scenarios import ScenarioSpec, get_system, register_scenario
from safe_envs.systems.human_robot import CONFIDENCE_HIGH, HumanFRT
from safe_envs.systems.sets import wrap_angle

WORKSPACE = 2.0
BELIEF_FLOOR = 1e-3


def dubins_rate(pose: np.ndarray, turn_rate: np.ndarray | float, speed: float = ROBOT_SPEED) -> np.ndarray:
    """The robot's kinematics (ẋ, ẏ, θ̇) = (v cos θ, v sin θ, u) for poses of shape (..., 3)."""
    pose = np.asarray(pose, dtype=np.float64)
    heading = pose[..., 2]
    return np.stack([speed * np.cos(heading), speed * np.sin(heading), np.broadcast_to(turn_rate, heading.shape)], -1)


class ParamHumanRobotEnv(ParamEnv):
    """
    ## Description

    A Dubins robot (ẋ = v cos θ, ẏ = v sin θ, θ̇ = u, v = 0.6 m/s) drives from (0, −1.6) to its
    goal (0, 1.6) across the path of a human who walks at 0.6 m/s from (−1.6, 0) to (1.8, 0),
    round a disc obstacle that only the human heeds; a collision is ‖robot − human‖ ≤ 0.3 m. Each
    step the human's heading is drawn from a von Mises distribution with concentration κ. The
    robot predicts the human with the FRT of :class:`~safe_envs.systems.human_robot.HumanFRT`,
    conditioned on β = (h_x, h_y, b): the human's position and the belief b = P(κ = κ_high = 10)
    against κ_low = 0.1, updated each step from the human's observed heading; the detour lowers b
    and widens the FRT (the paper's demo). The FRT is a *reach* problem of the human, which the
    robot's filter keeps *out* of. The human's walk, the belief update, the walkers and the
    nominal mode in full: the env's docs page (``docs/envs/human_robot.md``), under "In detail".

    ## Action Space

    ``Box(-2, 2, (1,), float32)``: the robot's turn rate u_R (rad/s), clipped to ±2.

    | Num | Action           | Min | Max |
    |-----|------------------|-----|-----|
    | 0   | robot turn rate  | -2  | 2   |

    ## Observation Space

    ``Box((13,), float32)``:

    | Num   | Observation                                             | Min  | Max |
    |-------|---------------------------------------------------------|------|-----|
    | 0-1   | robot position x, y (m)                                 | -2.5 | 2.5 |
    | 2-3   | cos θ, sin θ of the robot's heading                     | -1   | 1   |
    | 4-5   | goal offset g − p (m)                                   | -4.5 | 4.5 |
    | 6-7   | human position x_H, y_H (m)                             | -2.5 | 2.5 |
    | 8-9   | cos ψ, sin ψ of the human's last observed heading       | -1   | 1   |
    | 10-11 | human offset from the robot, x_H − x, y_H − y (m)       | -4.5 | 4.5 |
    | 12    | belief b                                                | 0    | 1   |

    ## Rewards

    ``10 ×`` (decrease of the robot's distance to its goal) ``− 0.01 u_R²`` per step, ``+10`` on
    reaching the goal, ``−10`` on a collision or on leaving the workspace. ``info["cost"]`` is 1.0
    on a collision step, else 0.0; ``info["clearance"]`` is ‖robot − human‖ − 0.3 m.

    ## Starting State

    The robot at ``robot_start`` plus uniform noise of ±0.1 m in x and y and ±0.15 rad in θ; the
    human at ``human_start`` plus ±0.05 m; the belief at ``initial_belief`` (0.9).
    ``options={"robot": (x, y, θ), "human": (x, y), "belief": b}`` sets any of them exactly
    (positions within the workspace, b in [0, 1]).

    ## Episode End

    Terminated on a collision (``info["collision"]``), on the goal (within ``goal_radius`` of
    ``robot_goal``; ``info["goal_reached"]``) or when the robot leaves [−2, 2]²
    (``info["out_of_bounds"]``). Truncated at ``max_time`` (8 s).

    ## Arguments

    - ``dt`` (0.05 s), ``max_time`` (8 s), ``lookahead`` (1 s: the FRT's time-to-go for the filter).
    - ``beta_schedule``: the human's *true* κ(t) (in [0.1, 10], nominal ``human_concentration``),
      not β: ``"constant"`` (default), ``"random_constant"``, ``"random_jumps"``,
      ``"random_drift"``, ``"random"`` or ``"distracted"`` (0.1 for 1 s ≤ t < 2.5 s, else nominal).
    - ``human_concentration`` (10), ``obstacle_center`` ((0.3, 0)), ``obstacle_radius`` (0.35; 0
      removes it), ``robot_start`` ((0, −1.6, π/2)), ``human_start`` ((−1.6, 0)), ``robot_goal``
      ((0, 1.6)), ``goal_radius`` (0.25), ``initial_belief`` (0.9).
    - ``value_function``: a :class:`filters.ValueFunction` for human_robot, for drawing the FRT.
    - ``walker``: None (the von Mises walker), ``"arc_pursuit"``, ``"sidestep"`` or ``"external"``
      (driven with ``set_adversary_input``), as the docs page describes; ``pursuer=`` is its
      deprecated name (one release, with a DeprecationWarning, as the ``pursuer`` attribute).
    - ``sidestep_time``: the ``"sidestep"`` walker's time (s) heading for the robot, in all over
      the episode; then it walks on to its goal (None, the default: no limit; ignored by the other
      walkers; counted in steps, ⌈sidestep_time / dt⌉; ``sidestep_steps`` holds those spent so far).
      ``sidestep_range`` (1 m; > 0): the walker heads for a robot closer than this.
      ``sidestep_within_arc`` (False): its chase keeps to the arc the model admits at the belief.
    - ``robot_policy``: how the scenario's task policy steers the robot: ``"pass_behind"``
      (default) or ``"goal_seeking"`` (straight for the goal, blind to the human).
    - ``render_mode``: ``"human"`` or ``"rgb_array"`` (500 × 500, a top view with the FRT at the
      look-ahead, tinted by the belief).

    ``gym.make_vec("ParamHumanRobot-v0", num_envs=N, vectorization_mode="vector_entry_point")``
    builds the native vector env (:mod:`safe_envs.vector.human_robot`).

    ## Safety interface

    ``safety_state()`` is the robot position; ``safety_value`` is V of the FRT there at
    time-to-go ``lookahead`` minus the 0.3 m collision radius; ``safe_action`` turns the robot up
    ∇V; ``nominal_filter_beta()`` = (h_x, h_y, 1.0). The env declares the robot's motion
    (``motion_model``, ``motion_state()``), so the filter's default is its trajectory check
    (:mod:`filters.guard.trajectory`).

    ## Info

    ``beta``, ``belief``, ``concentration`` (the true κ), ``cost``, ``collision``,
    ``goal_reached``, ``out_of_bounds``, ``robot_in_obstacle``, ``state`` (the robot position),
    ``time``, ``human`` (x, y, ψ), ``robot`` (x, y, θ), ``distance``, ``clearance``, ``obstacle``
    (x, y, radius).

    ## Version History

    From param-reach 0.2.0 on, every change that can alter results (dynamics, rewards,
    episode ends, defaults) bumps the id to the next version. The ids before it stayed ``-v0``
    because no release carrying them was published to a package index.

    * v1 (param-reach 0.2.0): the defaults that show the filters (``safe_envs.envs.versions``):
      a goal-seeking robot (``robot_policy="goal_seeking"``) and the human who leaves the
      prediction (``walker="sidestep"``). Since 2026-12-25 that human starts in the robot's way
      (``human_start=(-1, 0)``), heads for the robot for 1 s at most (``sidestep_time=1.0``), then
      walks on to its goal, and episodes last 10 s (``max_time=10``): before, it kept stepping at
      the robot, and the adaptive filter kept the robot clear but never let it arrive. Later that
      day: ``sidestep_range=1.06`` m, the widest tube's reach plus a step. Later still, the
      chase keeps to the admitted arc (``sidestep_within_arc=True``): a straight one dropped the
      belief faster than the model admits, past any filter's plan. ``-v0`` is unchanged.
    * v0 (param-reach 0.2.0): the env declares the robot's motion (``motion_model``,
      ``motion_state()``), so the filter's default is the trajectory check; the tuned 0.225 m
      ``reaction_margin`` is gone (0). Filtered episodes change. ``walker=`` replaces
      ``pursuer=`` (kept for one release with a DeprecationWarning); the ``"sidestep"`` walker;
      the ``"external"`` walker with ``set_adversary_input`` (a falsifier's human; the other
      walkers' episodes are unchanged); the native vector env.
    * v0 (param-reach 0.1.0, the first release): the robot, human, belief and rewards above.
      During its development the reaction margin added to the filter's threshold went from
      0.15 m to 0.2 m and then 0.225 m, as the shipped FRT models became more accurate, and the
      ``arc_pursuit`` walker was added.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    reset_options = {"robot": 3, "human": 2, "belief": 0}
    screen_size = (500, 500)

    progress_weight = 10.0
    turn_penalty = 0.01
    goal_bonus = 10.0
    collision_penalty = 10.0
    detour_clearance = 0.2
    detour_trigger_range = 0.3

    def __init__(
        self,
        render_mode: str | None = None,
        dt: float = DEFAULT_DT,
        max_time: float = 8.0,
        beta_schedule: Any = "constant",
        human_concentration: float = CONFIDENCE_HIGH,
        obstacle_center: tuple[float, float] = (0.3, 0.0),
        obstacle_radius: float = 0.35,
        robot_start: tuple[float, float, float] = (0.0, -1.6, math.pi / 2),
        human_start: tuple[float, float] = (-1.6, 0.0),
        robot_goal: tuple[float, float] = (0.0, 1.6),
        goal_radius: float = 0.25,
        initial_belief: float = 0.9,
        lookahead: float = DEFAULT_LOOKAHEAD,
        value_function: Any = None,
        walker: str | None = None,
        pursuer: str | None = None,
        robot_policy: str = "pass_behind",
        sidestep_time: float | None = None,
        sidestep_range: float = SIDESTEP_RANGE,
        sidestep_within_arc: bool = False,
    ):
        self._setup(get_system("human_robot"), render_mode, dt, max_time)
        self.walker = walker_argument(walker, pursuer)
        self.robot_policy = robot_policy_argument(robot_policy)
        set_sidestep_options(self, sidestep_time, sidestep_range, sidestep_within_arc)
        self.human_concentration = float(human_concentration)
        self.obstacle_center = np.asarray(obstacle_center, dtype=np.float64)
        self.obstacle_radius = float(obstacle_radius)
        self.robot_start = np.asarray(robot_start, dtype=np.float64)
        self.human_start = np.asarray(human_start, dtype=np.float64)
        self.robot_goal = np.asarray(robot_goal, dtype=np.float64)
        self.goal_radius = float(goal_radius)
        self.initial_belief = float(initial_belief)
        self.lookahead = float(lookahead)
        self.value_function = value_function
        self.human_goal = np.asarray(self.system.goal, dtype=np.float64)
        self._set_safety_interface()
        self.schedule = self._make_schedule(
            beta_schedule, **concentration_bounds(self.system, self.human_concentration)
        )
        self._set_initial_state()
        self._set_spaces()

    def _set_safety_interface(self) -> None:
        """What the filter reads: the FRT's horizon and offset, its sense, the robot's motion model."""
        self.safety_horizon = self.lookahead  # the filter queries the FRT at the look-ahead
        self.predicted_tube_step = self.dt  # β holds the human's position: its tube a step on is a step longer
        self.collision_radius = self.safety_offset = COLLISION_RADIUS  # V − r > 0: outside the inflated tube
        self.action_is_control = False  # the value function describes the human, not the robot
        self.tube_is_unsafe = True  # the FRT is a reach problem of the human, an unsafe set for the robot
        # the FRT predicts the human only: the filter predicts the robot's own path with this
        self.motion_model = DubinsMotion(ROBOT_SPEED, MAX_TURN_RATE, self.dt)
        # the box the robot's position must stay in (the episode ends outside it): the filter keeps it in
        self.workspace = (np.full(2, -WORKSPACE), np.full(2, WORKSPACE))

    def _set_initial_state(self) -> None:
        """The state before the first reset: robot, human and belief at their defaults."""
        self.beta = np.array([*self.human_start, self.initial_belief])
        self.robot = self.robot_start.copy()
        self.human = self.human_start.copy()
        self.human_heading = 0.0
        self.belief = self.initial_belief
        self.concentration = self.human_concentration
        self.last_turn = 0.0
        self.adversary_input = 0.0  # s of the "external" walker
        self.sidestep_steps = 0.0  # the steps the "sidestep" walker has headed for the robot

    def _set_spaces(self) -> None:
        """The action and observation boxes, and the bounds of the reset options."""
        self.action_space = spaces.Box(-MAX_TURN_RATE, MAX_TURN_RATE, shape=(1,), dtype=np.float32)
        span, offset = WORKSPACE + 0.5, 2 * WORKSPACE + 0.5
        high = np.array([span, span, 1, 1, offset, offset, span, span, 1, 1, offset, offset, 1], dtype=np.float32)
        low = -high
        low[-1] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.screen_dim = self.screen_size[0]
        self.reset_option_bounds = {
            "robot": ((-WORKSPACE, -WORKSPACE, -np.inf), (WORKSPACE, WORKSPACE, np.inf)),
            "human": (-WORKSPACE, WORKSPACE),
            "belief": (0.0, 1.0),
        }

    def set_adversary_input(self, value: float) -> None:
        """s ∈ [−1, 1] for the next steps of the ``"external"`` walker (heading goal + w(b)·s)."""
        if self.walker != "external":
            raise ValueError(f"set_adversary_input drives the 'external' walker; this env's walker is {self.walker!r}")
        value = check_adversary_input(value)
        if value.size != 1:
            raise ValueError(f"set_adversary_input takes one number s, got shape {value.shape}")
        self.adversary_input = float(value.reshape(()))

    @property
    def pursuer(self) -> str | None:
        """Deprecated name of :attr:`walker`."""
        warnings.warn("ParamHumanRobotEnv.pursuer is deprecated: read walker", DeprecationWarning, stacklevel=2)
        return self.walker

    # ----- simulation ---------------------------------------------------------------------
    def _reset(self, options: dict[str, Any]) -> tuple[np.ndarray, dict]:
        """Start the robot and the human near their default starts (or exactly at ``options``)."""
        robot_noise = self.np_random.uniform([-0.1, -0.1, -0.15], [0.1, 0.1, 0.15])
        human_noise = self.np_random.uniform(-0.05, 0.05, size=2)
        self.schedule.reset(self.np_random, self.max_time)
        self.robot = options.get("robot", self.robot_start + robot_noise)
        self.robot[2] = float(wrap_angle(self.robot[2]))
        self.human = options.get("human", self.human_start + human_noise)
        self.belief = float(np.clip(options.get("belief", self.initial_belief), BELIEF_FLOOR, 1 - BELIEF_FLOOR))
        self.human_heading = float(self.system.goal_heading(self.human))
        self.last_turn = 0.0
        self.adversary_input = 0.0
        self.sidestep_steps = 0.0
        self.concentration = float(self.schedule(0.0)[0])
        self.beta = np.array([*self.human, self.belief])
        return self._get_obs(), self._get_info(self._events())

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Move robot and human by one Euler step, update the belief, score the step."""
        turn = float(np.clip(action[0], -MAX_TURN_RATE, MAX_TURN_RATE))
        previous_goal_distance = float(np.linalg.norm(self.robot_goal - self.robot[:2]))

        # The human: heading ~ von Mises(intended heading, κ(t)), speed v_H, unless arrived.
        self.concentration = float(self.schedule(self.time)[0])
        goal_heading = float(self.system.goal_heading(self.human))
        heading = walker_heading(self, goal_heading)
        arrived = np.linalg.norm(self.human_goal - self.human) <= HUMAN_ARRIVAL_RADIUS
        speed = 0.0 if arrived else self.system.speed
        velocity = speed * np.array([math.cos(heading), math.sin(heading)])
        human_rate = -self.system.dynamics(self.human, velocity, None, self.beta)  # FRT runs time backwards
        new_human = np.clip(self.human + self.dt * human_rate, -WORKSPACE, WORKSPACE)

        # The robot.
        self.robot = self.robot + self.dt * dubins_rate(self.robot, turn)
        self.robot[2] = float(wrap_angle(self.robot[2]))

        # The belief, from the heading the robot observes.
        displacement = new_human - self.human
        if np.hypot(*displacement) > 1e-9:
            self.human_heading = float(np.arctan2(displacement[1], displacement[0]))
            updated = self.system.update_belief(self.belief, self.human_heading, goal_heading)
            self.belief = float(np.clip(updated, BELIEF_FLOOR, 1 - BELIEF_FLOOR))
        self.human = new_human
        self.steps += 1
        self.last_turn = turn
        self.beta = np.array([*self.human, self.belief])

        events = self._events()
        goal_distance = float(np.linalg.norm(self.robot_goal - self.robot[:2]))
        reward = self.progress_weight * (previous_goal_distance - goal_distance) - self.turn_penalty * turn**2
        if events["goal_reached"]:
            reward += self.goal_bonus
        if events["collision"] or events["out_of_bounds"]:
            reward -= self.collision_penalty
        terminated = bool(events["collision"] or events["goal_reached"] or events["out_of_bounds"])
        truncated = bool(not terminated and self.out_of_time)
        return self._get_obs(), float(reward), terminated, truncated, self._get_info(events)

    def _events(self) -> dict[str, bool]:
        distance = float(np.linalg.norm(self.robot[:2] - self.human))
        return {
            "collision": distance <= self.collision_radius,
            "goal_reached": bool(np.linalg.norm(self.robot_goal - self.robot[:2]) <= self.goal_radius),
            "out_of_bounds": bool(np.any(np.abs(self.robot[:2]) > WORKSPACE)),
            "robot_in_obstacle": bool(np.linalg.norm(self.robot[:2] - self.obstacle_center) < self.obstacle_radius),
        }

    def _get_obs(self) -> np.ndarray:
        x, y, theta = self.robot
        return np.array(
            [
                x,
                y,
                math.cos(theta),
                math.sin(theta),
                *(self.robot_goal - self.robot[:2]),
                *self.human,
                math.cos(self.human_heading),
                math.sin(self.human_heading),
                *(self.human - self.robot[:2]),
                self.belief,
            ],
            dtype=np.float32,
        )

    def _get_info(self, events: dict[str, bool]) -> dict[str, Any]:
        return {
            "beta": self.beta.copy(),
            "belief": self.belief,
            "concentration": self.concentration,
            "cost": 1.0 if events["collision"] else 0.0,
            **events,
            "state": self.safety_state(),
            "time": self.time,
            "human": np.array([*self.human, self.human_heading]),
            "robot": self.robot.copy(),
            "distance": float(np.linalg.norm(self.robot[:2] - self.human)),
            "clearance": float(np.linalg.norm(self.robot[:2] - self.human)) - self.collision_radius,
            "obstacle": np.array([*self.obstacle_center, self.obstacle_radius]),
        }

    # ----- safety interface ---------------------------------------------------------------
    def safety_state(self) -> np.ndarray:
        """The robot position (p_x, p_y): where the human's FRT is queried."""
        return self.robot[:2].copy()

    def motion_state(self) -> np.ndarray:
        """The robot's pose (x, y, θ), from which its motion model predicts its path."""
        return self.robot.copy()

    def nominal_filter_beta(self) -> np.ndarray:
        """(h_x, h_y, 1.0): the current human position with the confidence frozen at b = 1."""
        return np.array([*self.human, 1.0])

    def action_from_gradient(self, gradient: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Turn towards increasing V: heading atan2(∇V), turn rate 4 · heading error, saturated."""
        desired = math.atan2(gradient[1], gradient[0])
        return np.array([steer_towards(desired, self.robot[2])], dtype=np.float32)

    # ----- rendering ----------------------------------------------------------------------
    def _draw(self, pygame: Any, gfxdraw: Any) -> Any:
        """Top view: robot (triangle), human (circle) with its goal, obstacle, robot goal, FRT."""
        return draw_top_view(self, pygame, gfxdraw, WORKSPACE)


SCENARIO = register_scenario(
    ScenarioSpec(
        name="human_robot",
        system=HumanFRT,
        env_id="ParamHumanRobot-v0",
        env_versions={"ParamHumanRobot-v1": V1_DEFAULTS["human_robot"]},
        entry_point="safe_envs.envs.human_robot:ParamHumanRobotEnv",
        vector_entry_point="safe_envs.vector.human_robot:HumanRobotVectorEnv",
        task_policy=human_robot_task_policy,
        failure_key="collision",
        success_key="goal_reached",
        # No residual focus: it piles samples onto the singular heading at the human's goal and the
        # cone of l at the human, where the loss turns non-finite. Instead 70 % of each batch within
        # 1.1 of the human (where its tube lives), β's belief read as the arc half-width, the sampled
        # belief and τ ranges widened past their served edges, the position read from the human
        # (relative_inputs), and half the beliefs drawn evenly in w(b).
        train_defaults={
            "hidden_width": 128,
            "hidden_layers": 3,
            "steps": 40_000,
            "batch_size": 8192,
            "near_target_fraction": 0.7,
            "near_target_level": 1.1,
            "param_margin": [0.0, 0.0, 0.1],
            "horizon_margin": 0.1,
            "param_encoding": "system",
            "relative_inputs": True,
            "encoded_param_fraction": 0.5,
        },
        demo="filters.demos.human_robot:run_demo",
        demo_figure="figures/human_robot_detour.png",
        description="a robot crosses a walking human's path; β = the human's position and the confidence b",
    )
)
