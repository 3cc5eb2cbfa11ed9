"""A game of your own, from outside the package: a cart between two walls against a gust.

The second worked example of the docs' "Adding a scenario" guide, written from the guide alone.
The cart is a double integrator (position x, velocity v) with thrust |u| ≤ 1 against a gust
|d| ≤ β, β ∈ [0.05, 0.5] (the gust's strength, which may change during an episode). It must never
touch a wall at x = ±1. Every tool of the library takes it once this module is imported
(``--plugin docs/examples/gusty_cart.py`` on the command lines)::

    python train_filter.py gusty_cart --plugin docs/examples/gusty_cart.py --run-dir runs/gusty_cart

Its safe set is known in closed form (:func:`analytic_value`): against the strongest gust the cart
brakes at 1 − β, so it is safe while the wall ahead lies beyond its stopping distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

import safe_envs
from safe_envs.systems import Box, ControlAffineSystem
from safe_envs.systems.base import constant_bound
from safe_envs.systems.xp import array_namespace


def gust_low(state: Any, beta: Any) -> Any:
    """The gust's lowest value, −β, shape (..., 1)."""
    return -beta[..., 0:1]


def gust_high(state: Any, beta: Any) -> Any:
    """The gust's highest value, +β."""
    return beta[..., 0:1]


@dataclass(eq=False)
class GustyCart(ControlAffineSystem):
    """ẋ = v, v̇ = u + d, |u| ≤ 1, |d| ≤ β; avoid |x| ≥ 1. β ∈ [0.05, 0.5] (nominal 0.2)."""

    name = "gusty_cart"
    state_names = ("position", "velocity")
    beta_names = ("gust",)
    control_names = ("thrust",)
    disturbance_names = ("gust",)
    state_bounds = ((-1.0, 1.0), (-1.0, 1.0))
    # beyond |v| = 1 the network extrapolates, and over-estimates V there; the env lets the cart go
    # faster (full thrust reaches |v| ≈ 1.3 before the wall), so the filter keeps |v| ≤ 1: a
    # successor beyond those faces counts as unsafe (the walls at x = ±1 are the failure set already)
    unsafe_beyond_bounds = ((False, False), (True, True))
    beta_bounds = ((0.05, 0.5),)
    nominal_beta = (0.2,)
    # the longest stop, 1 / (1 − 0.5) = 2 s, fits the horizon: the tube has converged at τ = T
    horizon = 2.0
    problem = "avoid"

    wall: float = 1.0
    max_thrust: float = 1.0

    def __post_init__(self) -> None:
        self.control_set = Box(constant_bound(-self.max_thrust), constant_bound(self.max_thrust), dim=1)
        self.disturbance_set = Box(low=gust_low, high=gust_high, dim=1)

    def drift(self, state, beta):
        xp = array_namespace(state)
        return xp.stack([state[..., 1], 0 * state[..., 1]], axis=-1)

    def control_matrix(self, state, beta):
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([zero, zero + 1.0], axis=-1)[..., None]  # (..., n = 2, m = 1)

    def disturbance_matrix(self, state, beta):
        return self.control_matrix(state, beta)  # the gust acts where the thrust does

    def target(self, state, beta):
        xp = array_namespace(state)
        return self.wall - xp.abs(state[..., 0])  # ≤ 0 at or past a wall


def analytic_value(states: np.ndarray, beta: np.ndarray, wall: float = 1.0, horizon: float = 2.0) -> np.ndarray:
    """The true V(x, v, τ = T; β): the least distance to a wall over the cart's best play against the
    strongest gust, which pushes it on; braking at 1 − β, it stops after v/(1 − β) (or runs out of
    time at T), and a stopped cart holds its place (thrust 1 > β)."""
    position, velocity = states[:, 0], states[:, 1]
    gust = np.broadcast_to(np.asarray(beta, dtype=np.float64).reshape(-1, 1), (len(states), 1))[:, 0]
    braking = 1.0 - gust
    speed = np.abs(velocity)
    stop = np.clip(speed / braking, 0.0, horizon)
    travel = speed * stop - 0.5 * braking * stop**2
    ahead = np.where(velocity >= 0, position + travel, -position + travel)  # the farthest point towards the wall ahead
    behind = np.where(velocity >= 0, position, -position)  # the start, nearest the wall behind
    return np.minimum(wall - ahead, wall + behind)


class PushToWall:
    """The gust blows the cart towards the nearer wall at full strength (the env saturates it)."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        return np.array([1.0 if env.state[0] >= 0 else -1.0])


class RandomGust:
    """A gust uniform in ±β, drawn anew each step from the env's generator."""

    def reset(self, env: Any, rng: np.random.Generator) -> None:
        pass

    def act(self, env: Any) -> np.ndarray:
        return env.np_random.uniform(-env.beta[:1], env.beta[:1])


class GustyCartEnv(safe_envs.ParamEnv):
    """Drive the cart at the right wall as hard as you like; a gust (β) pushes it about.

    ``pursuer``: the gust's player: ``"pure_pursuit"`` (the default without a value function:
    towards the nearer wall), ``"random"``, ``"worst_case"`` (the value function's d*, with
    ``value_function=...``), or an object with ``reset(env, rng)`` and ``act(env)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    reset_options = {"state": 2}
    reset_option_bounds = {"state": ((-1.0, -1.0), (1.0, 1.0))}
    screen_size = (300, 100)
    goal_position = 0.5

    def __init__(
        self, render_mode=None, dt=0.01, max_time=4.0, beta_schedule="random", pursuer=None, value_function=None
    ):
        self._setup(safe_envs.get_system("gusty_cart"), render_mode, dt, max_time)
        self.schedule = self._make_schedule(beta_schedule)
        self.opponent = self._make_opponent(pursuer, value_function, {"pure_pursuit": PushToWall, "random": RandomGust})
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(
            np.array([-2.0, -2.0, 0.0], np.float32), np.array([2.0, 2.0, 0.5], np.float32), dtype=np.float32
        )
        self.state = np.zeros(2)

    def safety_state(self) -> np.ndarray:
        return self.state.copy()

    def _obs(self) -> np.ndarray:
        observation = np.array([*self.state, self.beta[0]], np.float32)
        return np.clip(observation, self.observation_space.low, self.observation_space.high)

    def _info(self) -> dict[str, Any]:
        clearance = float(self.system.target(self.state, self.beta))
        return {
            "beta": self.beta.copy(),
            "state": self.state.copy(),
            "time": self.time,
            "cost": float(clearance <= 0),
            "clearance": clearance,
            "collision": clearance <= 0,
            "goal_reached": bool(self.state[0] >= self.goal_position),
        }

    def _reset(self, options):
        start = np.array([self.np_random.uniform(-0.9, 0.3), self.np_random.uniform(-0.3, 0.3)])
        self.state = options.get("state", start)
        self.opponent.reset(self, self.np_random)
        self.schedule.reset(self.np_random, self.max_time)
        self.beta = self.schedule(self.time)
        return self._obs(), self._info()

    def _step(self, action):
        control = self.system.control_set.project(action, self.state, self.beta)
        gust = self.system.disturbance_set.project(self.opponent.act(self), self.state, self.beta)
        rate = self.system.dynamics(self.state, control, gust, self.beta)
        position_before = self.state[0]
        self.state = self.state + self.dt * rate
        self.steps += 1
        self.beta = self.schedule(self.time)
        info = self._info()
        info["disturbance"] = gust
        terminated = bool(info["collision"])
        truncated = bool(self.out_of_time and not terminated)
        reward = float(self.state[0] - position_before) - 10.0 * info["cost"]
        return self._obs(), reward, terminated, truncated, info

    def _draw(self, pygame, gfxdraw):
        surf = pygame.Surface(self.screen_size)
        surf.fill((255, 255, 255))
        to_px = lambda x: int((x + 1.1) / 2.2 * self.screen_size[0])  # noqa: E731
        for wall in (-self.system.wall, self.system.wall):
            pygame.draw.rect(surf, (60, 60, 60), pygame.Rect(to_px(wall), 0, 4, self.screen_size[1]))
        gfxdraw.filled_circle(surf, to_px(float(self.state[0])), 50, 8, (40, 90, 200))
        return surf


def thrust_right(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """The task policy (batched over env cores): full thrust towards the right wall, never brake."""
    return np.ones((len(cores), 1), dtype=np.float32)


SPEC = safe_envs.ScenarioSpec(
    name="gusty_cart",
    system=GustyCart,
    env_id="GustyCart-v0",
    entry_point=GustyCartEnv,
    task_policy=thrust_right,
    failure_key="collision",
    success_key="goal_reached",
    train_defaults={"hidden_width": 64, "hidden_layers": 3, "steps": 3000, "batch_size": 4096},
    description="a cart between two walls against a gust; β is the gust's strength",
)

if SPEC.name not in safe_envs.scenario_names():  # importing the module twice registers it once
    safe_envs.register_scenario(SPEC)
