"""ParamThreeVehicle-v0 and -v1: two evaders drive to their goals past a pursuer.

All three cars are the Dubins cars of :class:`~safe_envs.systems.three_vehicle.ThreeVehicle`;
β = (β_e1e2, β_e1p, β_e2p) sets the three pairwise collision radii and changes online (the
paper's "pursuer meets evaders of different sizes").
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import ParamEnv
from safe_envs.envs.three_vehicle_arguments import (
    along_the_lanes,
    lane_spread_argument,
    radii_jump_argument,
    start_clearance_argument,
    straight_line_clearance,
)
from safe_envs.envs.three_vehicle_opponents import (
    ARENA,
    ThreeVehiclePurePursuit,
    ThreeVehicleRandomPursuer,
    ThreeVehicleStraightPursuer,
    reflect_at_walls,
)
from safe_envs.envs.versions import V1_DEFAULTS
from safe_envs.opponents import Opponent
from safe_envs.scenarios import ScenarioSpec, get_system, register_scenario
from safe_envs.systems import ThreeVehicle
from safe_envs.systems.sets import wrap_angle

PAIR_NAMES = ("e1e2", "e1p", "e2p")
#: the most draws ``start_clearance`` takes for one start before it gives up
START_DRAWS = 1000


#: when the ``"radii_jump"`` schedule grows the radii (s)
RADII_JUMP_TIME = 0.5


def radii_jump(t: float, time: float = RADII_JUMP_TIME, value: float = 1.0) -> np.ndarray:
    """β(t) of ``beta_schedule="radii_jump"``: nominal (0, 0, 0) before ``time`` (s), (value, value,
    value) from then on (the comparison allows 1e-9 s so that k·dt lands on the intended side)."""
    return np.full(3, value if t >= time - 1e-9 else 0.0)


class ParamThreeVehicleEnv(ParamEnv):
    """
    ## Description

    Two evaders (the agent) cross the arena to their goals while a pursuer hunts them (the
    paper's "pursuer meets evaders of different sizes"). All three cars are the Dubins cars of
    :class:`~safe_envs.systems.three_vehicle.ThreeVehicle`: ẋ = 0.6 cos θ, ẏ = 0.6 sin θ,
    θ̇ = ω with |ω| ≤ 1.1, integrated with explicit Euler from ``system.dynamics``. The state (the
    system's order) is (x_e1, y_e1, θ_e1, x_e2, y_e2, θ_e2, x_p, y_p, θ_p). β = (β_e1e2, β_e1p,
    β_e2p) ∈ [−1, 1]³ sets the three pairwise collision radii R = 0.1875 β + 0.3125 ∈
    [0.125, 0.5] m (``system.collision_radii``) and follows ``beta_schedule``; nominal β = (0, 0, 0).
    This is an *avoid* game: V(x; β) ≤ 0 means the pursuer can force a collision of some pair
    within the horizon (2 s, ``ThreeVehicle.tube_horizon``).

    The cars drive on an **open plane** by default: the dynamics the value function was trained
    on; the camera follows their centroid. ``walls=True`` walls the arena in: a car that crosses a
    wall of [−1, 1]² is mirrored back in, billiard-style (``info["wall_bounce"]``); a bounce is an
    instant heading change outside the system's dynamics, so no filter's guarantee covers it.

    ## Action Space

    ``Box(-1.1, 1.1, (2,), float32)``, saturated by the system's control set:

    | Num | Action                 | Min  | Max |
    |-----|------------------------|------|-----|
    | 0   | evader 1 turn rate ω_e1 | -1.1 | 1.1 |
    | 1   | evader 2 turn rate ω_e2 | -1.1 | 1.1 |

    ## Observation Space

    ``Box((21,), float32)``. The position bounds are those of the open plane with the default
    ``max_time`` = 4 s (a car gets at most 0.6 m/s · ``max_time`` beyond the start box); with
    ``walls=True`` they are ±1 m and the goal offsets ±2.5 m:

    | Num   | Observation                                   | Min  | Max |
    |-------|-----------------------------------------------|------|-----|
    | 0-1   | evader 1 position x, y (m)                    | -3.5 | 3.5 |
    | 2-3   | evader 1 heading cos θ, sin θ                 | -1   | 1   |
    | 4-5   | evader 2 position x, y (m)                    | -3.5 | 3.5 |
    | 6-7   | evader 2 heading cos θ, sin θ                 | -1   | 1   |
    | 8-9   | pursuer position x, y (m)                     | -3.5 | 3.5 |
    | 10-11 | pursuer heading cos θ, sin θ                  | -1   | 1   |
    | 12-15 | each evader's goal offset g − p (m)           | -5   | 5   |
    | 16-17 | each evader's "goal reached" flag             | 0    | 1   |
    | 18-20 | β                                             | -1   | 1   |

    ## Rewards

    ``10 ×`` (decrease of each evader's distance to its goal, until it first gets within
    ``goal_radius`` of it), ``+5`` per evader when it does, ``−10`` on a collision.
    ``info["cost"]`` is 1.0 on a collision step, else 0.0; ``info["clearance"]`` (and
    ``info["distance"]``) is the closest pair's distance minus its collision radius.

    ## Starting State

    Evader 1 uniform in x ∈ [−0.85, −0.75], y ∈ [0.55, 0.65], heading east ± 0.2 rad, its goal
    near (0.8, 0.6); evader 2 mirrors it (x ∈ [0.75, 0.85], y ∈ [−0.65, −0.55], heading west
    ± 0.2 rad, goal near (−0.8, −0.6)); each goal ± 0.05 m uniform. The pursuer starts in
    x ∈ [−0.3, 0.3], y ∈ [−0.03, 0.03] with a uniform heading (v1: within ±30° of east or west,
    along the evaders' lanes, ``pursuer_heading_spread``). With ``start_clearance`` (v1: 0.1 m) the
    three cars are drawn again until every pair, each car driving straight on at its speed for the
    tube horizon (2 s), stays farther apart than its radius after the radii jump
    (β = ``radii_jump[1]``: 0.453 m in v1) plus ``start_clearance``: a start the jump would leave
    beyond recovery is not drawn (the env's own geometry, no value function; in v1 about 57 % of
    the box's draws pass). ``options={"state": 9-vector, "goals": ((x1, y1), (x2, y2))}`` gives an
    exact start and exact goals (positions in [−1, 1]²), taken as they are.

    ## Episode End

    Terminated on a collision (any pair at distance ≤ its R, i.e. ``system.target`` ≤ 0;
    ``info["collision_pair"]`` names it) or once both evaders have reached their goals
    (``info["goal_reached"]``; each evader's arrival is latched in
    ``info["evader_goals_reached"]``, the car keeps driving). Truncated at ``max_time`` (4 s).

    ## Arguments

    - ``dt`` (0.02 s), ``max_time`` (4 s), ``goal_radius`` (0.15 m), ``walls`` (False),
      ``pursuer_heading_spread`` (π: any heading), ``start_clearance`` (None: no rule; m, the
      straight-line clearance of the jumped radii, Starting State).
    - ``beta_schedule``: ``"constant"``, ``"random_constant"``, ``"random_jumps"``,
      ``"random_drift"``, ``"random"`` (default), ``"radii_jump"`` (β = 0, all radii 0.3125 m, until
      ``radii_jump[0]`` s, then all β = ``radii_jump[1]``; by default (0.5, 1.0): radii 0.5 m from
      0.5 s, grown radii a filter that keeps β nominal does not see) or a ``BetaSchedule``.
    - ``pursuer``: ``"worst_case"`` plays ``value_function.optimal_disturbance`` at the true β (it
      needs ``value_function=``); ``"pure_pursuit"`` turns towards the nearer evader (gain 4,
      saturated); ``"random"`` holds a uniform random turn rate for random periods (mean 0.5 s);
      ``"straight"`` never turns (for tests and demos); or any :class:`safe_envs.opponents.Opponent`.
      Default (None): ``"worst_case"`` when a value function is given, else ``"pure_pursuit"``.
    - ``value_function``: a :class:`filters.ValueFunction` for three_vehicle (the worst-case pursuer).
    - ``render_mode``: ``"human"`` or ``"rgb_array"`` (500 × 500, a top view).

    ``gym.make_vec("ParamThreeVehicle-v0", num_envs=N, vectorization_mode="vector_entry_point")``
    builds the native vector env (:mod:`safe_envs.vector.three_vehicle`).

    ## Safety interface

    The dynamics and l depend on relative positions only, so the filter sees the poses translated
    to the midpoint of the closest pair, with positions beyond the value function's box [−1, 1]²
    projected onto it (``system.canonical_state``). A projection onto a convex set never increases
    a distance, so no pair looks farther apart than it is.

    ## Info

    ``beta``, ``radii``, ``cost``, ``collision``, ``collision_pair``, ``goal_reached``,
    ``evader_goals_reached``, ``distances`` (the three pair distances), ``distance`` and
    ``clearance``, ``wall_bounce``, ``pursuer_turn_rate``, ``state`` (the safety state), ``time``.

    ## Version History

    From param-reach 0.2.0 on, every change that can alter results bumps the id; the ids before
    it stayed ``-v0`` (no release carrying them was published to a package index).

    * v1 (param-reach 0.2.0): the defaults that show the filters (``safe_envs.envs.versions``):
      the pursuer heads along the lanes (``pursuer_heading_spread=π/6``); the radii jump to 0.45 m
      at 0.1 s (``"radii_jump"``, ``radii_jump=(0.1, 0.75)``), and the cars start so that, driving
      straight, every pair clears the jumped radii by 0.1 m (``start_clearance=0.1``; during 0.2.0's
      development v1 had no such rule, and the jump left 16 % of its safe starts beyond recovery).
    * v0 (param-reach 0.2.0): the native vector env and the ``"radii_jump"`` schedule; the tube's
      horizon is 2 s (it was 1 s), so the worst-case pursuer plays the 2 s model's d*. Episodes of
      the other pursuers unchanged.
    * v0 (param-reach 0.1.0, the first release): the cars, rewards and episodes above. During its
      development the open plane became the default (the walled arena of earlier versions is
      ``walls=True``), and the safety state became the poses centred on the closest pair and
      projected onto the box (centring on the centroid could project two close cars onto one
      corner).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    reset_options = {"state": 9, "goals": (2, 2)}
    screen_size = (500, 500)

    progress_weight = 10.0
    arrival_bonus = 5.0
    collision_penalty = 10.0

    def __init__(
        self,
        render_mode: str | None = None,
        dt: float = 0.02,
        max_time: float = 4.0,
        beta_schedule: Any = "random",
        pursuer: str | Opponent | None = None,
        value_function: Any = None,
        goal_radius: float = 0.15,
        walls: bool = False,
        pursuer_heading_spread: float = math.pi,
        radii_jump: tuple[float, float] = (RADII_JUMP_TIME, 1.0),
        start_clearance: float | None = None,
    ):
        self._setup(get_system("three_vehicle"), render_mode, dt, max_time)
        self.walls = bool(walls)
        self.pursuer_heading_spread = lane_spread_argument(pursuer_heading_spread)
        self.value_function = value_function
        opponents = {
            "pure_pursuit": ThreeVehiclePurePursuit,
            "random": ThreeVehicleRandomPursuer,
            "straight": ThreeVehicleStraightPursuer,
        }
        self.opponent = self._make_opponent(pursuer, value_function, opponents)
        self.goal_radius = float(goal_radius)
        self.radii_jump = radii_jump_argument(radii_jump, self.system)
        self.start_clearance = start_clearance_argument(start_clearance)
        jump = functools.partial(globals()["radii_jump"], time=self.radii_jump[0], value=self.radii_jump[1])
        self.schedule = self._make_schedule(beta_schedule, named={"radii_jump": jump})

        self.state = np.zeros(9)
        self.goals = np.array([[0.8, 0.6], [-0.8, -0.6]])
        self.arrived = np.zeros(2, dtype=bool)
        self.pursuer_turn = 0.0
        self.bounced = np.zeros(3, dtype=bool)

        max_turn = self.system.max_turn_rate
        self.action_space = spaces.Box(-max_turn, max_turn, shape=(2,), dtype=np.float32)
        # on the open plane a car gets at most speed · max_time beyond the start box
        reach = ARENA if self.walls else ARENA + self.system.speed * self.max_time + 0.1
        cars = np.tile([reach, reach, 1.0, 1.0], 3)
        high = np.concatenate([cars, np.full(4, reach + ARENA + 0.5), np.ones(2), np.ones(3)]).astype(np.float32)
        low = -high
        low[16:18] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.screen_dim = self.screen_size[0]
        pose_low, pose_high = (-ARENA, -ARENA, -np.inf) * 3, (ARENA, ARENA, np.inf) * 3
        self.reset_option_bounds = {"state": (pose_low, pose_high), "goals": (-ARENA, ARENA)}

    # ----- simulation ---------------------------------------------------------------------
    def _reset(self, options: dict[str, Any]) -> tuple[np.ndarray, dict]:
        """Evaders on opposite sides, pursuer near the centre (all slightly randomised)."""
        rng = self.np_random
        state = self._draw_start(rng)
        if self.start_clearance is not None and "state" not in options:
            jumped = self.system.collision_radii(np.full(3, self.radii_jump[1]))
            speed, horizon = self.system.speed, self.system.horizon
            for _ in range(START_DRAWS - 1):
                if straight_line_clearance(state, jumped, speed, horizon) >= self.start_clearance:
                    break
                state = self._draw_start(rng)
            else:
                raise RuntimeError(f"no start with start_clearance={self.start_clearance} in {START_DRAWS} draws")
        self.goals = np.array([[0.8, 0.6], [-0.8, -0.6]]) + rng.uniform(-0.05, 0.05, (2, 2))
        state = options.get("state", state)
        self.goals = options.get("goals", self.goals)
        self.state = self.system.wrap_state(state)
        self.schedule.reset(rng, self.max_time)
        # the pursuer's initial turn rate (held by the random pursuer), drawn whatever the opponent
        self.pursuer_turn = float(rng.uniform(-self.system.max_turn_rate, self.system.max_turn_rate))
        self.opponent.reset(self, rng)
        self.arrived = np.zeros(2, dtype=bool)
        self.bounced = np.zeros(3, dtype=bool)
        self.beta = self.schedule(0.0)
        self._update_arrivals()
        return self._get_obs(), self._get_info(self._events())

    def _draw_start(self, rng: np.random.Generator) -> np.ndarray:
        """One draw of the start box: evaders on opposite sides, the pursuer near the centre."""
        evader_low = np.array([-0.85, 0.55, -0.2])
        evader_high = np.array([-0.75, 0.65, 0.2])
        e1 = rng.uniform(evader_low, evader_high)
        e2 = rng.uniform(evader_low, evader_high) * np.array([-1.0, -1.0, 1.0]) + np.array([0.0, 0.0, math.pi])
        pursuer = rng.uniform([-0.3, -0.03, -math.pi], [0.3, 0.03, math.pi])
        pursuer[2] = along_the_lanes(pursuer[2], self.pursuer_heading_spread)
        return np.concatenate([e1, e2, pursuer])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One Euler step of all three cars; then β(t + dt), collisions, goals and reward."""
        control = self.system.control_set.project(action, self.state, self.beta)
        raw = np.asarray(self.opponent.act(self), dtype=np.float64).reshape(1)
        disturbance = self.system.disturbance_set.project(raw, self.state, self.beta)
        self.pursuer_turn = float(disturbance[0])
        previous_distances = self._goal_distances()
        self.state = self.system.euler_step(self.state, control, disturbance, self.beta, self.dt)
        if self.walls:
            self.state, self.bounced = reflect_at_walls(self.state)
        self.steps += 1
        self.beta = self.schedule(self.time)

        was_arrived = self.arrived.copy()
        progress = np.where(was_arrived, 0.0, previous_distances - self._goal_distances())
        self._update_arrivals()
        events = self._events()
        reward = self.progress_weight * float(np.sum(progress))
        reward += self.arrival_bonus * float(np.sum(self.arrived & ~was_arrived))
        if events["collision"]:
            reward -= self.collision_penalty
        terminated = bool(events["collision"] or events["goal_reached"])
        truncated = bool(not terminated and self.out_of_time)
        return self._get_obs(), reward, terminated, truncated, self._get_info(events)

    def _goal_distances(self) -> np.ndarray:
        evaders = self.state[[0, 1, 3, 4]].reshape(2, 2)
        return np.hypot(*(self.goals - evaders).T)

    def _update_arrivals(self) -> None:
        self.arrived = self.arrived | (self._goal_distances() <= self.goal_radius)

    def _events(self) -> dict[str, Any]:
        margins = self.system.pairwise_distances(self.state) - self.system.collision_radii(self.beta)
        collision = bool(self.system.target(self.state, self.beta) <= 0)
        return {
            "collision": collision,
            "collision_pair": PAIR_NAMES[int(np.argmin(margins))] if collision else None,
            "goal_reached": bool(np.all(self.arrived)),
        }

    def _get_obs(self) -> np.ndarray:
        poses = self.state.reshape(3, 3)
        cars = np.stack([poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
        evaders = poses[:2, :2]
        parts = [cars.ravel(), (self.goals - evaders).ravel(), self.arrived.astype(np.float64), self.beta]
        return np.concatenate(parts).astype(np.float32)

    def _get_info(self, events: dict[str, Any]) -> dict[str, Any]:
        distances = self.system.pairwise_distances(self.state)
        radii = self.system.collision_radii(self.beta)
        return {
            "beta": self.beta.copy(),
            "radii": radii,
            "cost": 1.0 if events["collision"] else 0.0,
            **events,
            "evader_goals_reached": self.arrived.copy(),
            "distances": distances,
            # the closest pair's clearance, distance − R (≤ 0: a collision), for the evaluation tables
            "distance": float(np.min(distances - radii)),
            "clearance": float(np.min(distances - radii)),
            "wall_bounce": bool(np.any(self.bounced)),
            "pursuer_turn_rate": self.pursuer_turn,
            "state": self.safety_state(),
            "time": self.time,
        }

    # ----- safety interface ---------------------------------------------------------------
    def safety_state(self) -> np.ndarray:
        """The 9D state in the value function's coordinates: wrapped angles; on the open plane,
        positions relative to the closest pair and projected onto the box [−1, 1]²."""
        if self.walls:
            return self.system.wrap_state(self.state.copy())
        return self.system.canonical_state(self.state.copy())

    def view_center(self) -> np.ndarray:
        """Where the camera looks: the arena's centre, or on the open plane the cars' centroid."""
        return np.zeros(2) if self.walls else self.state.reshape(3, 3)[:, :2].mean(axis=0)

    def nominal_filter_beta(self) -> np.ndarray:
        """The nominal β (0, 0, 0)."""
        return self.nominal_beta.copy()

    # ----- rendering ----------------------------------------------------------------------
    def _draw(self, pygame: Any, gfxdraw: Any) -> Any:
        """Top view: evaders (blue, green) with their pursuer radius, pursuer (red), goals."""

        bound = 1.1 * ARENA
        scale = self.screen_dim / (2 * bound)
        cx0, cy0 = self.view_center()
        to_px = lambda x, y: (int(round((x - cx0 + bound) * scale)), int(round((bound - y + cy0) * scale)))
        surf = pygame.Surface((self.screen_dim, self.screen_dim))
        surf.fill((255, 255, 255))
        if self.walls:
            corners = [to_px(-ARENA, -ARENA), to_px(ARENA, -ARENA), to_px(ARENA, ARENA), to_px(-ARENA, ARENA)]
            pygame.draw.lines(surf, (0, 0, 0), True, corners, 2)
        else:  # a 0.5 m grid fixed to the ground shows the motion of the followed camera
            for line in np.arange(math.floor((cx0 - bound) * 2) / 2, cx0 + bound, 0.5):
                pygame.draw.line(surf, (225, 225, 225), to_px(line, cy0 - bound), to_px(line, cy0 + bound), 1)
            for line in np.arange(math.floor((cy0 - bound) * 2) / 2, cy0 + bound, 0.5):
                pygame.draw.line(surf, (225, 225, 225), to_px(cx0 - bound, line), to_px(cx0 + bound, line), 1)

        colors = [(40, 90, 220), (40, 170, 80), (220, 40, 40)]
        light = [(200, 215, 250), (200, 240, 210)]
        radii = self.system.collision_radii(self.beta)
        poses = self.state.reshape(3, 3)
        for evader in range(2):
            cx, cy = to_px(*self.goals[evader])
            gfxdraw.filled_circle(surf, cx, cy, int(self.goal_radius * scale), light[evader])
            gfxdraw.aacircle(surf, cx, cy, int(self.goal_radius * scale), colors[evader])
            px, py = to_px(*poses[evader, :2])
            gfxdraw.aacircle(surf, px, py, max(1, int(radii[1 + evader] * scale)), colors[evader])
        shape = np.array([[0.08, 0.0], [-0.05, 0.045], [-0.05, -0.045]])
        for car in range(3):
            x, y, theta = poses[car]
            rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
            points = [to_px(*(corner + (x, y))) for corner in shape @ rotation.T]
            gfxdraw.filled_polygon(surf, points, colors[car])
            gfxdraw.aapolygon(surf, points, colors[car])

        return surf


def three_vehicle_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """Each evader turns towards its goal (gain 2, saturated), batched over env cores."""
    states = np.stack([core.state for core in cores])
    goals = np.stack([core.goals for core in cores])  # (N, 2, 2)
    limit = cores[0].system.max_turn_rate
    actions = []
    for car in range(2):
        offset = goals[:, car] - states[:, 3 * car : 3 * car + 2]
        desired = np.arctan2(offset[:, 1], offset[:, 0])
        actions.append(np.clip(2.0 * wrap_angle(desired - states[:, 3 * car + 2]), -limit, limit))
    return np.stack(actions, axis=1).astype(np.float32)


SCENARIO = register_scenario(
    ScenarioSpec(
        name="three_vehicle",
        system=ThreeVehicle,
        env_id="ParamThreeVehicle-v0",
        env_versions={"ParamThreeVehicle-v1": V1_DEFAULTS["three_vehicle"]},
        entry_point="safe_envs.envs.three_vehicle:ParamThreeVehicleEnv",
        vector_entry_point="safe_envs.vector.three_vehicle:ThreeVehicleVectorEnv",
        task_policy=three_vehicle_task_policy,
        failure_key="collision",
        success_key="goal_reached",
        worst_case_opponent=True,
        eval_env_kwargs={"pursuer": "worst_case"},
        # sized to a 2-core CPU
        train_defaults={"hidden_width": 192, "hidden_layers": 3, "steps": 24_000, "batch_size": 8192},
        demo="filters.demos.three_vehicle:run_demo",
        demo_figure="figures/three_vehicle_slices.png",
        description="two evaders drive to their goals past a pursuer; β sets the three collision radii",
    )
)
