"""A scenario of your own, from outside the package: a cart that must brake before a wall.

The worked example of the docs' "Adding a scenario" guide. The cart is a double integrator
(position x, velocity v) whose acceleration is bounded by β, its braking authority, which can
drop during an episode (worn brakes). It must never reach the wall at x = 0.8 m. Every tool of
the library takes it once this module is imported (``--plugin braking_wall`` on the command
lines, with this folder on ``PYTHONPATH``)::

    PYTHONPATH=docs/examples python train_filter.py braking_wall --plugin braking_wall --run-dir runs/braking_wall

Its tube is known in closed form (:func:`analytic_value`), so the trained model can be checked
against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

import safe_envs
from safe_envs.systems import Box, ControlAffineSystem
from safe_envs.systems.xp import array_namespace


def braking_low(state: Any, beta: Any) -> Any:
    """The lowest acceleration, −β: a bound is a function of (state, β), shape (..., 1)."""
    return -beta[..., 0:1]


def braking_high(state: Any, beta: Any) -> Any:
    """The highest acceleration, +β."""
    return beta[..., 0:1]


@dataclass(eq=False)
class BrakingWall(ControlAffineSystem):
    """ẋ = v, v̇ = u with |u| ≤ β; avoid x ≥ ``wall``. β ∈ [0.5, 1.5] m/s² (nominal 1)."""

    name = "braking_wall"
    state_names = ("position", "velocity")
    beta_names = ("braking",)
    control_names = ("acceleration",)
    state_bounds = ((-1.0, 1.0), (-1.0, 1.0))
    # full throttle carries the cart past v = 1, where the network extrapolates: the filter keeps
    # the speed within the box (a successor beyond these faces counts as unsafe)
    unsafe_beyond_bounds = ((False, False), (True, True))
    beta_bounds = ((0.5, 1.5),)
    nominal_beta = (1.0,)
    # the longest stop, v/β = 1/0.5 = 2 s, fits the horizon: the tube has converged at τ = T
    horizon = 2.0
    problem = "avoid"

    wall: float = 0.8  # a physical constant: a dataclass field, recorded in the model's JSON

    def __post_init__(self) -> None:
        self.control_set = Box(low=braking_low, high=braking_high, dim=1)

    def drift(self, state, beta):
        xp = array_namespace(state)
        return xp.stack([state[..., 1], 0 * state[..., 1]], axis=-1)

    def control_matrix(self, state, beta):
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([zero, zero + 1.0], axis=-1)[..., None]  # (..., n = 2, m = 1)

    def target(self, state, beta):
        return self.wall - state[..., 0]  # ≤ 0 at or past the wall


def analytic_value(states: np.ndarray, beta: np.ndarray, wall: float = 0.8, horizon: float = 2.0) -> np.ndarray:
    """The true V(x, τ = T; β): the wall's distance from the farthest point reached under full braking."""
    position, velocity = states[:, 0], states[:, 1]
    braking = np.broadcast_to(np.asarray(beta, dtype=np.float64).reshape(-1, 1), (len(states), 1))[:, 0]
    stop = np.clip(velocity / braking, 0.0, horizon)
    farthest = position + np.maximum(velocity, 0.0) * stop - 0.5 * braking * stop**2
    return wall - farthest


class BrakingWallEnv(safe_envs.ParamEnv):
    """Drive the cart up to the wall as fast as you dare; β (the braking authority) may drop."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    reset_options = {"state": 2}
    reset_option_bounds = {"state": ((-1.0, -1.0), (0.8, 1.0))}
    screen_size = (300, 100)
    goal_position = 0.5

    def __init__(self, render_mode=None, dt=0.01, max_time=3.0, beta_schedule="random"):
        self._setup(safe_envs.get_system("braking_wall"), render_mode, dt, max_time)
        self.schedule = self._make_schedule(beta_schedule)
        high = float(self.system.beta_high[0])
        # the action space is the widest control; the control set saturates it to ±β(t)
        self.action_space = spaces.Box(-high, high, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(
            np.array([-2.0, -2.0, 0.5], np.float32), np.array([2.0, 2.0, 1.5], np.float32), dtype=np.float32
        )
        self.state = np.zeros(2)

    def safety_state(self) -> np.ndarray:
        return self.state.copy()  # the value function's coordinates

    def _obs(self) -> np.ndarray:
        observation = np.array([*self.state, self.beta[0]], np.float32)
        return np.clip(observation, self.observation_space.low, self.observation_space.high)

    def _info(self, cost: float = 0.0) -> dict[str, Any]:
        clearance = float(self.system.target(self.state, self.beta))
        return {
            "beta": self.beta.copy(),  # the keys every env's info carries: beta, state, time, cost, clearance
            "state": self.state.copy(),
            "time": self.time,
            "cost": cost,
            "clearance": clearance,
            "collision": clearance <= 0,  # the spec's failure_key
            "goal_reached": bool(self.state[0] >= self.goal_position),  # its success_key
        }

    def _reset(self, options):
        start = np.array([self.np_random.uniform(-0.9, -0.3), self.np_random.uniform(0.0, 0.5)])
        self.state = options.get("state", start)
        self.schedule.reset(self.np_random, self.max_time)  # draw this episode's β schedule
        self.beta = self.schedule(self.time)  # and set β: the filter reads env.beta
        return self._obs(), self._info()

    def _step(self, action):
        control = self.system.control_set.project(action, self.state, self.beta)  # saturate to ±β
        rate = self.system.dynamics(self.state, control, None, self.beta)
        position_before = self.state[0]
        self.state = self.state + self.dt * rate
        self.steps += 1  # the env's clock: time = steps · dt
        self.beta = self.schedule(self.time)  # β after the step; forgetting this leaves β at its start value
        info = self._info()
        info["cost"] = float(info["collision"])
        terminated = bool(info["collision"])
        truncated = bool(self.out_of_time and not terminated)
        reward = float(self.state[0] - position_before) - 10.0 * info["cost"]
        return self._obs(), reward, terminated, truncated, info

    def _draw(self, pygame, gfxdraw):
        surf = pygame.Surface(self.screen_size)
        surf.fill((255, 255, 255))
        to_px = lambda x: int((x + 1.0) / 2.0 * self.screen_size[0])  # noqa: E731
        pygame.draw.rect(surf, (60, 60, 60), pygame.Rect(to_px(self.system.wall), 0, 4, self.screen_size[1]))
        gfxdraw.filled_circle(surf, to_px(float(self.state[0])), 50, 8, (40, 90, 200))
        return surf


def full_throttle(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """The task policy (batched over env cores): accelerate at the wall, never brake."""
    return np.full((len(cores), 1), 1.5, dtype=np.float32)


SPEC = safe_envs.ScenarioSpec(
    name="braking_wall",
    system=BrakingWall,
    env_id="BrakingWall-v0",
    entry_point=BrakingWallEnv,
    task_policy=full_throttle,
    failure_key="collision",
    success_key="goal_reached",
    # β and τ sampled 10 % past their served edges, where a network fits worst (as for Air3D)
    train_defaults={
        "hidden_width": 64,
        "hidden_layers": 3,
        "steps": 6000,
        "batch_size": 4096,
        "param_margin": 0.1,
        "horizon_margin": 0.1,
    },
    description="a cart brakes before a wall; β is its braking authority",
)

if SPEC.name not in safe_envs.scenario_names():  # importing the module twice registers it once
    safe_envs.register_scenario(SPEC)
