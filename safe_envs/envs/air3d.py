"""ParamAir3D-v0 and -v1: an evader heads north while an adversarial pursuer tries to ram it.

The safety-relevant part is the relative Dubins game of :class:`safe_envs.systems.Air3D`; the
parameter β shifts the evader's turn-rate bound to 4 + β and may change during an episode
(e.g. an "engine failure"). The env simulates that relative game with the system description and
keeps the evader's absolute pose alongside, so that the task (head north) and the rendering can
live in the absolute frame. The pursuer's simple players are in
:mod:`safe_envs.envs.air3d_opponents`.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from safe_envs.core import ParamEnv, check_flag
from safe_envs.envs.air3d_opponents import Air3DPurePursuit, Air3DRandomPursuer
from safe_envs.envs.air3d_schedules import engine_failure, recoverable_beta
from safe_envs.envs.versions import V1_DEFAULTS
from safe_envs.opponents import Opponent
from safe_envs.scenarios import ScenarioSpec, get_system, register_scenario
from safe_envs.schedules import BetaSchedule
from safe_envs.systems import Air3D, wrap_angle


def heading_controller(evader_theta: float | np.ndarray, bound: float | np.ndarray) -> float | np.ndarray:
    """The paper's task controller: hold heading π/2 (north) with gain 4, clipped to ±bound.

    ω = clip(4 · wrap(π/2 − θ), −bound, bound). Works on floats and on arrays.
    """
    omega = np.clip(4.0 * wrap_angle(math.pi / 2 - np.asarray(evader_theta, dtype=np.float64)), -bound, bound)
    return float(omega) if np.ndim(omega) == 0 else omega


def start_radii_argument(radii: tuple[float, float], collision_radius: float) -> tuple[float, float]:
    """(r_low, r_high) of the pursuer's start annulus, beyond the collision radius; ValueError otherwise."""
    low, high = (float(r) for r in radii)
    if not collision_radius < low <= high <= 1.0:
        raise ValueError(f"start_radii must satisfy {collision_radius} < r_low ≤ r_high ≤ 1, got {radii!r}")
    return low, high


class ParamAir3DEnv(ParamEnv):
    """
    ## Description

    Two Dubins cars with speed 0.75 m/s. The evader (the agent) wants to head north into the goal
    band y ≥ 0.6; the pursuer tries to come within 0.25 m of it. The evader's turn rate is bounded
    by 4 + β with β ∈ [−1.5, 1.5] (nominal 1.0) following ``beta_schedule``; the pursuer turns at
    most 3 rad/s. The relative state x = (x1, x2, x3) is the pursuer's position in the evader's
    frame and the relative heading θp − θe; it is what the value function takes
    (``info["state"]``, :meth:`safety_state`). It is integrated with the system description
    (explicit Euler, step ``dt``), and the evader's absolute pose (xe, ye, θe) alongside with
    the same control; the pursuer's absolute pose follows from the two. This is the paper's
    "engine failure" scenario: the system is :class:`safe_envs.systems.Air3D`, an *avoid*
    problem (V(x; β) ≤ 0 means the pursuer can force a collision within the horizon, 1 s).

    ## Action Space

    ``Box(-5.5, 5.5, (1,), float32)``: the evader's turn rate (rad/s).

    | Num | Action            | Min  | Max |
    |-----|-------------------|------|-----|
    | 0   | evader turn rate  | -5.5 | 5.5 |

    The env saturates it to the *current* bound ±(4 + β) with the system's control set, so an
    action beyond the bound has the effect of the bound (5.5 = 4 + the largest β).

    ## Observation Space

    ``Box((9,), float32)``, clipped to the box (the exact state is in ``info``). The position
    bounds are those of the default ``max_time`` = 1 s and grow with it (the relative ones by
    1.5 m per second, the evader's by 0.75 m per second):

    | Num | Observation                                        | Min   | Max  |
    |-----|----------------------------------------------------|-------|------|
    | 0   | x1: pursuer position in the evader's frame, ahead (m) | -2.5 | 2.5 |
    | 1   | x2: pursuer position in the evader's frame, left (m)  | -2.5 | 2.5 |
    | 2   | sin x3 (relative heading)                          | -1    | 1    |
    | 3   | cos x3                                             | -1    | 1    |
    | 4   | xe: evader position (m)                            | -2.25 | 2.25 |
    | 5   | ye: evader position (m)                            | -2.25 | 2.25 |
    | 6   | sin θe (evader heading)                            | -1    | 1    |
    | 7   | cos θe                                             | -1    | 1    |
    | 8   | β: current turn-rate parameter (bound 4 + β)       | -1.5  | 1.5  |

    ## Rewards

    Per step ``10 · Δye`` (progress north), ``+5`` once, on the first step that reaches the goal
    band ye ≥ 0.6, and ``−10`` on a collision step. ``info["cost"]`` is 1.0 on a collision step,
    else 0.0.

    ## Starting State

    Evader uniform in [−0.5, 0.5]² with a uniform heading; the pursuer's relative position uniform
    (by area) in the annulus ``start_radii`` (0.4 ≤ ‖(x1, x2)‖ ≤ 1.0; in v1 from 0.5 m, 0.25 m
    clear of a collision) with a uniform relative heading. ``options``
    sets it exactly: ``{"evader": (x, y, θ)}``, ``{"relative": (x1, x2, x3)}`` or both (the
    missing part is drawn at random; positions beyond the observation bounds are refused). The
    paper's demo starts at evader (0.25, −0.25, π/2), relative (0.6, −0.3, π/2). β starts at the
    schedule's value at t = 0.

    ## Episode End

    Terminated on a collision (‖(x1, x2)‖ ≤ 0.25; ``info["collision"]``) and, with
    ``terminate_on_goal=True``, on reaching the goal band. Truncated at ``max_time`` (1 s by
    default: the paper's demo runs the full second, so reaching the goal does not end it by
    default). ``info["goal_reached"]`` is whether the evader is in the band *now*; an evaluation
    counts an episode as a success if the flag was ever set, even one that collides later.

    ## Arguments

    ``gym.make("ParamAir3D-v0", beta_schedule="engine_failure", dt=0.0025)`` is the paper's demo
    setting.

    - ``beta_schedule``: ``"engine_failure"`` (β = 1.0, −1.5 on [0.0025, 0.25) s, then 1.0),
      ``"constant"`` (nominal), ``"random_constant"``, ``"random_jumps"``, ``"random_drift"``,
      ``"random"`` (default; one random kind per episode) or a :class:`safe_envs.schedules.BetaSchedule`.
    - ``dt`` (0.0025 s) and ``max_time`` (1.0 s); ``start_radii`` ((0.4, 1.0) m).
    - ``recoverable_drops`` (False; True in v1): a drop in β waits until the pursuer is far enough
      that the state lies outside the tube at the new β (:mod:`safe_envs.envs.air3d_schedules`).
    - ``pursuer``: ``"worst_case"``: ω_p = d*(x; β) from ``value_function``'s gradient at the true
      current β (the adversary the reachable set assumes); outside the value function's state box
      (‖x1‖ or ‖x2‖ > 1), where its gradient means nothing, it falls back to pure pursuit.
      ``"pure_pursuit"``: turns towards the evader, ω_p = clip(6 · bearing error, −3, 3).
      ``"random"``: ω_p uniform in [−3, 3] each step. Default (None): ``"worst_case"`` when a
      ``value_function`` is given, else ``"pure_pursuit"``. Any object with ``reset(env, rng)``
      and ``act(env)`` (:class:`safe_envs.opponents.Opponent`) may play the pursuer instead.
    - ``value_function``: a :class:`filters.ValueFunction` for air3d, for the worst-case pursuer
      and the BRT drawing (the env never loads one itself).
    - ``horizon``: time-to-go of the value function queries (default: the model's horizon).
    - ``terminate_on_goal`` (False).
    - ``render_mode``: ``"human"`` or ``"rgb_array"`` (600 × 600; the BRT slice at the current
      x3 and β is drawn where a value function is given).

    ``gym.make_vec("ParamAir3D-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds
    the native vector env (:mod:`safe_envs.vector.air3d`), the same episodes as N single envs.

    ## Info

    ``beta`` (current true β), ``cost``, ``collision``, ``goal_reached``, ``distance``
    (‖(x1, x2)‖), ``clearance`` (distance − 0.25 m), ``state`` (x1, x2, x3), ``evader`` and
    ``pursuer`` (absolute x, y, θ: :attr:`evader` and :attr:`pursuer_pose`), ``time``;
    after a step also ``control`` (the saturated evader turn rate) and ``disturbance`` (ω_p).

    ## Version History

    From param-reach 0.2.0 on, every change that can alter results (dynamics, rewards,
    episode ends, defaults) bumps the id to the next version. The ids before it stayed ``-v0``
    because no release carrying them was published to a package index.

    * v1 (param-reach 0.2.0): the defaults that show the filters (``safe_envs.envs.versions``):
      the pursuer starts at least 0.5 m away (``start_radii=(0.5, 1.0)``), and the evaluation's
      2 s episodes at dt = 0.005 s (``max_time=2.0``, ``dt=0.005``); turn-rate drops wait until
      the evader can recover (``recoverable_drops=True``; during 0.2.0's development v1 had no such
      rule, and a drop could put a safe state inside the grown tube). ``-v0`` is unchanged.
    * v0 (param-reach 0.2.0): the native vector env; the pursuer's absolute pose is
      ``env.pursuer_pose`` (``env.pursuer`` still works, with a DeprecationWarning); the pure-pursuit
      and random pursuers live in :mod:`safe_envs.envs.air3d_opponents`. Episodes unchanged.
    * v0 (param-reach 0.1.0, the first release): the evader, pursuer, rewards and schedules above.
      Reset options outside the simulated region and non-finite or wrongly shaped actions are
      refused with an error naming them.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    reset_options = {"evader": 3, "relative": 3}
    screen_size = (600, 600)

    goal_y = 0.6
    progress_scale = 10.0
    goal_bonus = 5.0
    collision_penalty = 10.0
    start_box = 0.5
    start_radii = (0.4, 1.0)
    brt_grid = 41

    heading_controller = staticmethod(heading_controller)

    def __init__(
        self,
        render_mode: str | None = None,
        beta_schedule: str | BetaSchedule = "random",
        dt: float = 0.0025,
        max_time: float = 1.0,
        pursuer: str | Opponent | None = None,
        value_function: Any = None,
        horizon: float | None = None,
        terminate_on_goal: bool = False,
        start_radii: tuple[float, float] = (0.4, 1.0),
        recoverable_drops: bool = False,
    ):
        self._setup(get_system("air3d"), render_mode, dt, max_time)
        self.start_radii = start_radii_argument(start_radii, self.system.collision_radius)
        self.schedule = self._make_schedule(beta_schedule, named={"engine_failure": engine_failure})
        self.recoverable_drops = check_flag("recoverable_drops", recoverable_drops)
        self.value_function = value_function
        self.horizon = horizon
        self.opponent = self._make_opponent(
            pursuer, value_function, {"pure_pursuit": Air3DPurePursuit, "random": Air3DRandomPursuer}, horizon
        )
        self.terminate_on_goal = bool(terminate_on_goal)

        max_rate = float(self.system.evader_turn_bound(self.system.beta_high[None])[0])
        self.action_space = spaces.Box(-max_rate, max_rate, shape=(1,), dtype=np.float32)
        relative_reach = self.start_radii[1] + (self.system.evader_speed + self.system.pursuer_speed) * self.max_time
        absolute_reach = self.start_box + self.system.evader_speed * self.max_time + 1.0
        high = np.array(
            [relative_reach, relative_reach, 1, 1, absolute_reach, absolute_reach, 1, 1, self.system.beta_high[0]],
            dtype=np.float32,
        )
        low = -high
        low[8] = self.system.beta_low[0]
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.reset_option_bounds = {
            "relative": ((-relative_reach, -relative_reach, -np.inf), (relative_reach, relative_reach, np.inf)),
            "evader": ((-absolute_reach, -absolute_reach, -np.inf), (absolute_reach, absolute_reach, np.inf)),
        }

        self.relative = np.zeros(3)
        self.evader = np.zeros(3)
        self.goal_seen = False
        self._brt_cache: tuple[Any, Any] | None = None

    # ----- poses ------------------------------------------------------------------------
    @property
    def pursuer_pose(self) -> np.ndarray:
        """The pursuer's absolute pose (x, y, θ), recovered from the evader's pose and x."""
        xe, ye, theta = self.evader
        x1, x2, x3 = self.relative
        cos, sin = math.cos(theta), math.sin(theta)
        return np.array([xe + cos * x1 - sin * x2, ye + sin * x1 + cos * x2, float(wrap_angle(theta + x3))])

    @property
    def pursuer(self) -> np.ndarray:
        """Deprecated name of :attr:`pursuer_pose` (``pursuer=`` of the constructor names its player)."""
        warnings.warn("ParamAir3DEnv.pursuer is deprecated: read pursuer_pose", DeprecationWarning, stacklevel=2)
        return self.pursuer_pose

    def safety_state(self) -> np.ndarray:
        """The relative state (x1, x2, x3), the value function's coordinates."""
        return self.relative.copy()

    def turn_bound(self) -> float:
        """The evader's current turn-rate bound 4 + β."""
        return float(self.system.evader_turn_bound(self.beta[None])[0])

    # ----- the pursuer ------------------------------------------------------------------
    def _disturbance(self) -> np.ndarray:
        """ω_p from the opponent for the current state, saturated to the pursuer's set."""
        raw = np.asarray(self.opponent.act(self), dtype=np.float64).reshape(1)
        return self.system.disturbance_set.project(raw, self.relative, self.beta)

    # ----- gym API ----------------------------------------------------------------------
    def _get_obs(self) -> np.ndarray:
        x1, x2, x3 = self.relative
        xe, ye, theta = self.evader
        obs = np.array(
            [x1, x2, math.sin(x3), math.cos(x3), xe, ye, math.sin(theta), math.cos(theta), self.beta[0]],
            dtype=np.float32,
        )
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _get_info(self, cost: float = 0.0) -> dict[str, Any]:
        distance = float(math.hypot(self.relative[0], self.relative[1]))
        return {
            "beta": self.beta.copy(),
            "cost": float(cost),
            "collision": distance <= self.system.collision_radius,
            "goal_reached": bool(self.evader[1] >= self.goal_y),
            "distance": distance,
            "clearance": distance - self.system.collision_radius,
            "state": self.relative.copy(),
            "evader": self.evader.copy(),
            "pursuer": self.pursuer_pose,
            "time": self.time,
        }

    def _reset(self, options: dict[str, Any]):
        """Draw (or set, from ``options``) the initial poses and this episode's β schedule."""
        rng = self.np_random
        # Draw everything, then override, so that the random stream does not depend on options.
        evader = np.array([*rng.uniform(-self.start_box, self.start_box, 2), rng.uniform(-math.pi, math.pi)])
        r_low, r_high = self.start_radii
        radius = math.sqrt(rng.uniform(r_low**2, r_high**2))
        bearing, heading = rng.uniform(-math.pi, math.pi, 2)
        relative = np.array([radius * math.cos(bearing), radius * math.sin(bearing), heading])
        evader = options.get("evader", evader)
        relative = options.get("relative", relative)
        evader[2] = wrap_angle(evader[2])
        self.evader = evader
        self.relative = self.system.wrap_state(relative)
        self.schedule.reset(rng, self.max_time)
        self.opponent.reset(self, rng)
        self.beta = self.schedule(self.time)
        self.goal_seen = bool(self.evader[1] >= self.goal_y)
        self._brt_cache = None
        return self._get_obs(), self._get_info()

    def _step(self, action: np.ndarray):
        """Apply the saturated turn rate for one Euler step of length dt against the pursuer."""
        state, params = self.relative, self.beta
        control = self.system.control_set.project(action, state, params)
        disturbance = self._disturbance()

        xe, ye, theta = self.evader
        speed = self.system.evader_speed
        self.evader = np.array(
            [
                xe + self.dt * speed * math.cos(theta),
                ye + self.dt * speed * math.sin(theta),
                float(wrap_angle(theta + self.dt * control[0])),
            ]
        )
        self.relative = self.system.euler_step(state, control, disturbance, params, self.dt)
        self.steps += 1
        distance = math.hypot(self.relative[0], self.relative[1])
        scheduled = self.schedule(self.time)
        self.beta = recoverable_beta(params, scheduled, distance) if self.recoverable_drops else scheduled
        collision = distance <= self.system.collision_radius
        reached = self.evader[1] >= self.goal_y
        reward = self.progress_scale * (self.evader[1] - ye)
        if reached and not self.goal_seen:
            reward += self.goal_bonus
        self.goal_seen = self.goal_seen or reached
        if collision:
            reward -= self.collision_penalty
        terminated = bool(collision or (self.terminate_on_goal and reached))
        truncated = bool(self.out_of_time and not terminated)

        info = self._get_info(cost=1.0 if collision else 0.0)
        info["control"] = control.copy()
        info["disturbance"] = disturbance.copy()
        return self._get_obs(), float(reward), terminated, truncated, info

    # ----- rendering --------------------------------------------------------------------
    def brt_slice(self) -> tuple[np.ndarray, np.ndarray]:
        """V on a grid of relative positions at the current x3 and β: (grid coordinates, V (G, G)).

        Cached per (x3, β) rounded to 0.01, so a rendered episode costs few network passes.
        """
        key = (round(float(self.relative[2]), 2), round(float(self.beta[0]), 2))
        if self._brt_cache is not None and self._brt_cache[0] == key:
            return self._brt_cache[1]
        low, high = self.system.state_low[:2], self.system.state_high[:2]
        axis = np.linspace(low[0], high[0], self.brt_grid)
        axis2 = np.linspace(low[1], high[1], self.brt_grid)
        g1, g2 = np.meshgrid(axis, axis2, indexing="ij")
        states = np.stack([g1.ravel(), g2.ravel(), np.full(g1.size, key[0])], axis=1)
        values = self.value_function.with_options(clamp_beta=True).value(states, self.beta, self.horizon)
        result = (np.stack([axis, axis2]), values.reshape(g1.shape))
        self._brt_cache = (key, result)
        return result

    def _draw(self, pygame: Any, gfxdraw: Any) -> Any:
        """The absolute frame: goal band, BRT slice (if a value function is given), both cars."""
        size = self.screen_size[0]

        # The view is [−1.6, 1.6]² unless the evader leaves it; then it follows the evader.
        half = 1.6
        center = np.zeros(2)
        if np.any(np.abs(self.evader[:2]) > half - 0.3):
            center = self.evader[:2].copy()
        scale = size / (2 * half)

        def to_px(point: np.ndarray) -> tuple[int, int]:  # world → surface pixels (y flipped at the end)
            return int((point[0] - center[0] + half) * scale), int((point[1] - center[1] + half) * scale)

        surf = pygame.Surface((size, size))
        surf.fill((255, 255, 255))
        goal_px = to_px(np.array([0.0, self.goal_y]))[1]
        if goal_px < size:
            pygame.draw.rect(surf, (200, 240, 200), pygame.Rect(0, max(goal_px, 0), size, size - max(goal_px, 0)))
            pygame.draw.line(surf, (40, 160, 40), (0, goal_px), (size, goal_px), 2)

        evader_px = to_px(self.evader[:2])
        if self.value_function is not None:
            _, values = self.brt_slice()
            rgba = np.zeros(values.shape + (4,), dtype=np.uint8)
            rgba[values < 0] = (230, 60, 60, 110)
            brt = pygame.Surface(values.shape, pygame.SRCALPHA)
            pygame.surfarray.pixels3d(brt)[...] = rgba[..., :3]
            pygame.surfarray.pixels_alpha(brt)[...] = rgba[..., 3]
            span = int(2 * self.system.state_high[0] * scale)
            brt = pygame.transform.smoothscale(brt, (span, span))
            brt = pygame.transform.rotate(brt, -math.degrees(self.evader[2]))  # surface y is flipped later
            surf.blit(brt, brt.get_rect(center=evader_px))

        radius_px = int(self.system.collision_radius * scale)
        gfxdraw.aacircle(surf, *evader_px, radius_px, (200, 30, 30))

        def car(pose: np.ndarray, color: tuple[int, int, int]) -> None:
            x, y, theta = pose
            length, width = 0.1, 0.045
            corners = [(length, 0.0), (-length / 2, width), (-length / 2, -width)]
            cos, sin = math.cos(theta), math.sin(theta)
            points = [to_px(np.array([x + cos * a - sin * b, y + sin * a + cos * b])) for a, b in corners]
            gfxdraw.aapolygon(surf, points, color)
            gfxdraw.filled_polygon(surf, points, color)

        car(self.evader, (40, 90, 200))
        car(self.pursuer_pose, (200, 30, 30))

        return pygame.transform.flip(surf, False, True)


def air3d_task_policy(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """The paper's task controller for a batch of envs: head north with gain 4, clipped to the current bound."""
    headings = np.array([core.evader[2] for core in cores])
    bounds = np.array([core.turn_bound() for core in cores])
    return np.asarray(heading_controller(headings, bounds), dtype=np.float32).reshape(-1, 1)


SCENARIO = register_scenario(
    ScenarioSpec(
        name="air3d",
        system=Air3D,
        env_id="ParamAir3D-v0",
        env_versions={"ParamAir3D-v1": V1_DEFAULTS["air3d"]},
        entry_point="safe_envs.envs.air3d:ParamAir3DEnv",
        vector_entry_point="safe_envs.vector.air3d:Air3DVectorEnv",
        task_policy=air3d_task_policy,
        failure_key="collision",
        success_key="goal_reached",
        worst_case_opponent=True,
        eval_env_kwargs={"dt": 0.005, "max_time": 2.0, "beta_schedule": "random", "pursuer": "worst_case"},
        # sized to a 2-core CPU
        train_defaults={
            "hidden_width": 128,
            "hidden_layers": 3,
            "steps": 36_000,
            "batch_size": 8192,
            "focus_fraction": 0.5,
            # β and τ sampled 0.1 past their served edges, so the weakest evader (β = −1.5) is not
            # learned at the rim of the sampled box
            "param_margin": 0.1,
            "horizon_margin": 0.1,
        },
        demo="filters.demos.air3d:run_demo",
        demo_figure="figures/air3d_engine_failure.png",
        description="an evader avoids an adversarial pursuer; β shifts its turn-rate bound",
    )
)
