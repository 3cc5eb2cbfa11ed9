"""ParamRocketLanding-v0 and -v1: land a planar rocket on a pad that drifts sideways.

The dynamics and the target set are those of :class:`safe_envs.systems.RocketLanding`; the
parameter β is the pad's horizontal centre and follows ``beta_schedule`` during an episode.
This is a *reach* problem: V(x; β) ≤ 0 means the pad can still be reached within the value
function's horizon.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import ParamEnv
from safe_envs.envs.versions import V1_DEFAULTS
from safe_envs.scenarios import ScenarioSpec, get_system, register_scenario
from safe_envs.schedules import BetaSchedule
from safe_envs.systems import RocketLanding


def drifting_pad(t: float, centre: float = 0.5) -> np.ndarray:
    """The demo's drifting pad: a tanh-shaped slide from 0 to −20 m, halfway at ``centre`` (s),
    plus a small fast wobble."""
    return np.array([-10.0 * (math.tanh(7.0 * (t - centre)) + 1.0) + 0.5 * math.sin(20.0 * math.pi * t)])


class ParamRocketLandingEnv(ParamEnv):
    """
    ## Description

    A planar rocket modelled as a rod, state (y, z, θ, ẏ, ż, θ̇) (m, m, rad, m/s, m/s, rad/s):
    ÿ = u1 cos θ − u2 sin θ, z̈ = u1 sin θ + u2 cos θ − 9.81, θ̈ = 0.3 u1. It must reach the
    pad region {|y − β| ≤ 20, z ≤ 20}, whose centre β ∈ [−20, 20] m (nominal 0) moves during the
    episode following ``beta_schedule``, before a 1 s landing deadline. Explicit Euler with step
    ``dt`` on the system description (:class:`safe_envs.systems.RocketLanding`); θ is kept in
    [−π, π). The system is a *reach-avoid* problem: V(x; β) ≤ 0 means the pad can be reached
    within the time-to-go without touching the ground (z < 0) on the way.

    ## Action Space

    ``Box(-250, 250, (2,), float32)``: thrust per unit mass (m/s²).

    | Num | Action                        | Min  | Max |
    |-----|-------------------------------|------|-----|
    | 0   | u1: lateral thrust            | -250 | 250 |
    | 1   | u2: thrust along the rod      | -250 | 250 |

    The env saturates it to the disk ‖u‖ ≤ 250 (the system's control set) by radial scaling.

    ## Observation Space

    ``Box((8,), float32)``, scaled and clipped to the box (the exact state is in ``info``):

    | Num | Observation               | Min  | Max |
    |-----|---------------------------|------|-----|
    | 0   | (y − β) / 100: offset from the pad centre | -3 | 3 |
    | 1   | z / 100: altitude         | -0.5 | 3   |
    | 2   | sin θ                     | -1   | 1   |
    | 3   | cos θ                     | -1   | 1   |
    | 4   | ẏ / 100                   | -5   | 5   |
    | 5   | ż / 100                   | -5   | 5   |
    | 6   | θ̇ / 10                    | -5   | 5   |
    | 7   | β / 20: the pad centre    | -1   | 1   |

    ## Rewards

    Potential-based shaping ``−(d' − d)/10`` with d the distance (m) from (y, z) to the pad
    region at the current β, minus ``0.01 · (‖u‖/250)²`` thrust cost per step, ``+10`` on
    landing and ``−10`` on a crash or when the episode ends without a landing.
    ``info["cost"]`` is 1.0 on a crash step, else 0.0.

    ## Starting State

    Uniform in the box ``start_low``–``start_high``: y ∈ [−60, 60], z ∈ [40, 100], θ ∈ [−0.2, 0.2],
    ẏ ∈ [−10, 10], ż ∈ [−20, 0], θ̇ ∈ [−0.5, 0.5]; in v1 low beside the pad, where the reach
    filter can still land it: y ∈ [0, 30], z ∈ [25, 40], θ ∈ [−0.1, 0.1], ẏ ∈ [−5, 5], ż ∈ [−10, 0],
    θ̇ ∈ [−0.2, 0.2]. ``options={"state": (y, z, θ, ẏ, ż, θ̇)}`` sets it exactly (within |y| ≤ 200,
    0 ≤ z ≤ 250, |ẏ|, |ż| ≤ 500, |θ̇| ≤ 50). The drifting-pad demo (``python -m filters.demos
    rocket_landing``) starts at (30, 140, 0, 0, −10, 0); the reference implementation's start is
    (30, 60, 0, 0, −10, 0). β starts at the schedule's value at t = 0.

    ## Episode End

    Terminated when ``landed`` (the state reaches the target set, ``system.target ≤ 0``: the
    reach set has no touchdown-speed condition) or on a ``crash`` (z ≤ 0 outside the pad, or
    leaving the box |y| ≤ 200, z ≤ 250). Truncated at ``max_time``, by default the
    ``landing_deadline`` (1 s, the value function's horizon). The last step of an episode that
    did not land sets ``info["missed"]`` (a crash, or the deadline passed): the scenario's
    failure. ``info["landed"]`` is its success.

    ## Arguments

    - ``beta_schedule``: ``"drift"`` (the demo: β(t) = −10 (tanh(7(t − t_d)) + 1) + 0.5 sin(20πt),
      t_d = ``drift_time``, 0.5 s; in v1 the default schedule, at 0.25 s: the pad slides away early),
      ``"constant"`` (β = 0), ``"random_constant"``, ``"random_jumps"``, ``"random_drift"``,
      ``"random"`` (default) or a :class:`safe_envs.schedules.BetaSchedule`.
    - ``dt`` (0.01 s), ``landing_deadline`` (1.0 s, at most the value function's horizon),
      ``max_time`` (default: the deadline); ``start_low``, ``start_high`` (6 numbers each).
    - ``render_mode``: ``"human"`` or ``"rgb_array"`` (720 × 420, a side view).

    ``gym.make_vec("ParamRocketLanding-v0", num_envs=N, vectorization_mode="vector_entry_point")``
    builds the native vector env (:mod:`safe_envs.vector.rocket_landing`).

    ## Safety interface

    A reach filter keeps the state inside {V < 0}: the pad stays reachable *by the deadline*.
    ``safety_horizon`` is therefore the time left until ``landing_deadline`` (not a receding 1 s:
    "reachable within the next second" holds almost everywhere and would never make the rocket
    land), so the filter leaves the policy alone for as long as the deadline can still be met
    and steers in at the last moment.

    ## Info

    ``beta`` (current pad centre), ``cost``, ``landed``, ``crash``, ``missed``, ``distance`` (to the pad
    region, m), ``clearance`` (altitude z, m: ≤ 0 at ground contact), ``state`` (the 6 states),
    ``time``; after a step also ``control`` (the saturated thrust).

    ## Version History

    From param-reach 0.2.0 on, every change that can alter results (dynamics, rewards,
    episode ends, defaults) bumps the id to the next version. The ids before it stayed ``-v0``
    because no release carrying them was published to a package index.

    * v1 (param-reach 0.2.0): the defaults that show the filters (``safe_envs.envs.versions``):
      starts low beside the pad (above), and the pad that slides away early (``beta_schedule=
      "drift"``, ``drift_time=0.25``). ``-v0`` is unchanged.
    * v0 (param-reach 0.2.0): the native vector env. Episodes unchanged.
    * v0 (param-reach 0.1.0, the first release): the rocket, pad and rewards above. During its
      development the episode became the landing deadline (the filter queries V at the time left
      until it, and a miss is a failure), and the shipped model became reach-avoid (the ground is
      a constraint, ``RocketLanding(ground_avoidance=True)``); before, a low, fast-falling start
      could "reach" the pad region under the ground.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    reset_options = {"state": 6}
    screen_size = (720, 420)

    landing_bonus = 10.0
    crash_penalty = 10.0
    shaping_scale = 0.1
    thrust_cost = 0.01
    box_half_width = 200.0
    box_height = 250.0
    start_low = np.array([-60.0, 40.0, -0.2, -10.0, -20.0, -0.5])
    start_high = np.array([60.0, 100.0, 0.2, 10.0, 0.0, 0.5])
    obs_scale = np.array([100.0, 100.0, 1.0, 1.0, 100.0, 100.0, 10.0, 20.0])

    def __init__(
        self,
        render_mode: str | None = None,
        beta_schedule: str | BetaSchedule = "random",
        dt: float = 0.01,
        max_time: float | None = None,
        landing_deadline: float = 1.0,
        start_low: tuple[float, ...] | None = None,
        start_high: tuple[float, ...] | None = None,
        drift_time: float = 0.5,
    ):
        system = get_system("rocket_landing")
        self._set_start_box(start_low, start_high)
        self.landing_deadline = float(landing_deadline)
        if not 0 < self.landing_deadline <= system.horizon + 1e-9:
            raise ValueError(f"landing_deadline must lie in (0, {system.horizon:g}] s, the value function's horizon")
        self._setup(system, render_mode, dt, self.landing_deadline if max_time is None else max_time)
        self.drift_time = float(drift_time)
        drift = drifting_pad if self.drift_time == 0.5 else functools.partial(drifting_pad, centre=self.drift_time)
        self.schedule = self._make_schedule(beta_schedule, named={"drift": drift})

        thrust = self.system.max_thrust
        self.action_space = spaces.Box(-thrust, thrust, shape=(2,), dtype=np.float32)
        high = np.array([3.0, 3.0, 1.0, 1.0, 5.0, 5.0, 5.0, 1.0], dtype=np.float32)
        low = -high
        low[1] = -0.5
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

        self.state = np.zeros(6)
        self.last_control = np.zeros(2)
        edge, top = self.box_half_width, self.box_height
        self.reset_option_bounds = {
            "state": ((-edge, 0.0, -np.inf, -500, -500, -50), (edge, top, np.inf, 500, 500, 50))
        }

    def _set_start_box(self, low: tuple[float, ...] | None, high: tuple[float, ...] | None) -> None:
        """The box of the uniform initial state (None: the class's; ValueError unless low ≤ high, 6 each)."""
        low = self.start_low if low is None else np.asarray(low, dtype=np.float64)
        high = self.start_high if high is None else np.asarray(high, dtype=np.float64)
        if low.shape != (6,) or high.shape != (6,) or not np.all(low <= high) or not np.all(np.isfinite(low + high)):
            raise ValueError(f"start_low and start_high must be 6 finite numbers with low ≤ high, got {low}, {high}")
        self.start_low, self.start_high = low, high

    def safety_state(self) -> np.ndarray:
        """The state (y, z, θ, ẏ, ż, θ̇), the value function's coordinates."""
        return self.state.copy()

    @property
    def safety_horizon(self) -> float:
        """Time-to-go until the landing deadline: the τ at which the filter queries V."""
        return min(max(self.landing_deadline - self.time, 0.0), self.system.horizon)

    def pad_distance(self, state: np.ndarray | None = None, beta: np.ndarray | None = None) -> float:
        """Euclidean distance (m) from (y, z) to the pad region {|y − β| ≤ 20, z ≤ 20}."""
        state = self.state if state is None else state
        beta = self.beta if beta is None else beta
        dy = max(abs(state[0] - beta[0]) - self.system.pad_half_width, 0.0)
        dz = max(state[1] - self.system.pad_height, 0.0)
        return math.hypot(dy, dz)

    def _events(self) -> tuple[bool, bool]:
        """(landed, crash) at the current state and β."""
        landed = bool(self.system.target(self.state, self.beta) <= 0)
        y, z = self.state[0], self.state[1]
        outside = abs(y) > self.box_half_width or z > self.box_height
        return landed, bool(not landed and (z <= 0 or outside))

    def _get_obs(self) -> np.ndarray:
        y, z, theta, y_dot, z_dot, theta_dot = self.state
        beta = self.beta[0]
        raw = np.array([y - beta, z, math.sin(theta), math.cos(theta), y_dot, z_dot, theta_dot, beta])
        obs = (raw / self.obs_scale).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _get_info(self, cost: float = 0.0, missed: bool = False) -> dict[str, Any]:
        landed, crash = self._events()
        return {
            "beta": self.beta.copy(),
            "cost": float(cost),
            "landed": landed,
            "crash": crash,
            "missed": missed,
            "distance": self.pad_distance(),
            "clearance": float(self.state[1]),
            "state": self.state.copy(),
            "time": self.time,
        }

    def _reset(self, options: dict[str, Any]):
        """Draw (or set, from ``options["state"]``) the initial state and this episode's β schedule."""
        state = self.np_random.uniform(self.start_low, self.start_high)
        self.state = self.system.wrap_state(options.get("state", state))
        self.schedule.reset(self.np_random, self.max_time)
        self.beta = self.schedule(self.time)
        self.last_control = np.zeros(2)
        return self._get_obs(), self._get_info()

    def _step(self, action: np.ndarray):
        """Apply the saturated thrust for one Euler step of length dt."""
        control = self.system.control_set.project(action, self.state, self.beta)
        before = self.pad_distance()
        self.state = self.system.euler_step(self.state, control, None, self.beta, self.dt)
        self.steps += 1
        self.beta = self.schedule(self.time)
        self.last_control = control

        landed, crash = self._events()
        reward = -self.shaping_scale * (self.pad_distance() - before)
        reward -= self.thrust_cost * float(np.sum(control**2)) / self.system.max_thrust**2
        if landed:
            reward += self.landing_bonus
        terminated = landed or crash
        truncated = bool(self.out_of_time and not terminated)
        missed = crash or truncated
        if missed:
            reward -= self.crash_penalty
        info = self._get_info(cost=1.0 if crash else 0.0, missed=missed)
        info["control"] = control.copy()
        return self._get_obs(), float(reward), terminated, truncated, info

    # ----- rendering --------------------------------------------------------------------
    def _draw(self, pygame: Any, gfxdraw: Any) -> Any:
        """Side view: sea line, the pad and its target region at the current β, the rocket and its flame."""
        width, height = self.screen_size
        font = self.font(18)

        # World window: y ∈ [−120, 120] m, z ∈ [−15, 125] m (aspect of the screen).
        scale = width / 240.0
        ground_px = height - int(15 * scale)

        def to_px(y: float, z: float) -> tuple[int, int]:
            return int((y + 120.0) * scale), int(ground_px - z * scale)

        surf = pygame.Surface((width, height))
        surf.fill((225, 238, 250))
        pygame.draw.rect(surf, (70, 110, 170), pygame.Rect(0, ground_px, width, height - ground_px))

        half, pad_height, beta = self.system.pad_half_width, self.system.pad_height, self.beta[0]
        left, top = to_px(beta - half, pad_height)
        region = pygame.Surface((int(2 * half * scale), int(pad_height * scale)), pygame.SRCALPHA)
        region.fill((60, 180, 60, 60))
        surf.blit(region, (left, top))
        pygame.draw.rect(surf, (30, 140, 30), pygame.Rect(left, ground_px - 4, int(2 * half * scale), 6))

        for altitude in range(0, 121, 20):  # altitude scale on the left
            _, row = to_px(0.0, altitude)
            pygame.draw.line(surf, (80, 80, 80), (0, row), (8, row), 1)
            surf.blit(font.render(f"{altitude} m", True, (80, 80, 80)), (11, row - 6))

        y, z, theta = self.state[:3]
        axis = np.array([-math.sin(theta), math.cos(theta)])  # along the rod (u2 pushes this way)
        lateral = np.array([math.cos(theta), math.sin(theta)])  # u1 pushes this way
        length, radius = 12.0, 1.5
        base, tip = np.array([y, z]), np.array([y, z]) + length * axis
        corners = [base + radius * lateral, tip + radius * lateral, tip - radius * lateral, base - radius * lateral]
        rod = [to_px(*c) for c in corners]
        gfxdraw.aapolygon(surf, rod, (60, 60, 60))
        gfxdraw.filled_polygon(surf, rod, (60, 60, 60))

        u1, u2 = self.last_control
        thrust = u1 * lateral + u2 * axis
        magnitude = float(np.hypot(*thrust))
        if magnitude > 1e-6:
            back = -thrust / magnitude
            flame_tip = base + back * (3.0 + 12.0 * magnitude / self.system.max_thrust)
            side = np.array([-back[1], back[0]]) * radius
            flame = [to_px(*(base + side)), to_px(*flame_tip), to_px(*(base - side))]
            gfxdraw.aapolygon(surf, flame, (240, 140, 30))
            gfxdraw.filled_polygon(surf, flame, (240, 140, 30))

        return surf


def rocket_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """Descend at 15 m/s with zero lateral speed, upright: gravity compensation plus PD terms.

    It does not know where the pad is; landing on it is the reach filter's job.
    """
    return descent_thrust(np.stack([core.state for core in cores]))


def descent_thrust(states: np.ndarray) -> np.ndarray:
    """:func:`rocket_task_policy` on rocket states (N, 6): thrusts (N, 2), float32."""
    _, _, theta, y_dot, z_dot, theta_dot = states.T
    lateral_accel = -2.0 * y_dot
    vertical_accel = 9.81 + 3.0 * (-15.0 - z_dot)
    # world-frame acceleration → body-frame thrust (u1 lateral, u2 along the rod)
    u1 = np.cos(theta) * lateral_accel + np.sin(theta) * vertical_accel
    u2 = -np.sin(theta) * lateral_accel + np.cos(theta) * vertical_accel
    u1 = u1 - (20.0 * theta + 8.0 * theta_dot) / 0.3
    return np.clip(np.stack([u1, u2], axis=1), -250, 250).astype(np.float32)


SCENARIO = register_scenario(
    ScenarioSpec(
        name="rocket_landing",
        system=RocketLanding,
        env_id="ParamRocketLanding-v0",
        env_versions={"ParamRocketLanding-v1": V1_DEFAULTS["rocket_landing"]},
        entry_point="safe_envs.envs.rocket_landing:ParamRocketLandingEnv",
        vector_entry_point="safe_envs.vector.rocket_landing:RocketLandingVectorEnv",
        task_policy=rocket_task_policy,
        failure_key="missed",
        success_key="landed",
        eval_env_kwargs={"dt": 0.01, "beta_schedule": "random"},
        # sized to a 2-core CPU; on a GPU the reference scale is e.g.
        # --hidden-width 512 --batch-size 32768 --steps 100000
        train_defaults={"hidden_width": 192, "hidden_layers": 3, "steps": 24_000, "batch_size": 8192},
        demo="filters.demos.rocket_landing:run_demo",
        demo_figure="figures/rocket_drifting_pad.png",
        description="land a planar rocket on a pad that drifts sideways; β is the pad's centre",
    )
)
