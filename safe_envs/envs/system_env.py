"""An env made from a system description alone, for a system that has no scenario env.

:class:`SystemEnv` steps a :class:`~safe_envs.systems.base.ControlAffineSystem` as it stands: the
action is the system's control (saturated by its control set), the disturbance is the adversary's
(``set_adversary_input``, zero until one is set), β follows ``beta_schedule``, and the dynamics are
the system's ``euler_step``. Its vector form, :class:`safe_envs.vector.system_env.SystemVectorEnv`,
is the engine's env for a plugin system: the falsifier steps it under the vector safety filter as
it steps a scenario's own vector env.

An episode ends where the system's problem is decided: an avoid problem when l ≤ 0 (``failure``),
a reach problem when l ≤ 0 (``reached``) or, with a constraint, when g > 0 (``failure``). The
reward is 0 (there is no task beyond the problem); ``cost`` is 1.0 on a failure step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_envs.core import ParamEnv
from safe_envs.schedules import BetaSchedule
from safe_envs.systems.base import ControlAffineSystem

__all__ = ["SystemEnv", "actuator_box", "problem_events"]


def actuator_box(system: ControlAffineSystem) -> gym.spaces.Box:
    """The actuator box: the control set's extent over the parameter box (as the envs' action spaces)."""
    rng = np.random.default_rng(0)
    p = system.beta_dim
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * p, indexing="ij")).reshape(p, -1).T if p <= 6 else np.zeros((0, p))
    unit = np.concatenate([corners, rng.uniform(0.0, 1.0, (64, p))])
    params = system.beta_low + unit * (system.beta_high - system.beta_low)
    states = rng.uniform(system.state_low, system.state_high, (len(params), system.state_dim))
    points = np.asarray(system.control_set.sample_dense(16, states, params), dtype=np.float64)
    low, high = points.reshape(-1, system.control_dim).min(axis=0), points.reshape(-1, system.control_dim).max(axis=0)
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def problem_events(system: ControlAffineSystem, states: np.ndarray, params: np.ndarray) -> dict[str, np.ndarray]:
    """l, and the failure and reached flags of the system's problem at ``states`` (..., n)."""
    target = np.asarray(system.target(states, params), dtype=np.float64)
    inside = target <= 0
    if system.problem == "avoid":
        return {"target": target, "failure": inside, "reached": np.zeros_like(inside)}
    failure = np.zeros_like(inside)
    if system.has_constraint:
        failure = np.asarray(system.constraint(states, params), dtype=np.float64) > 0
    return {"target": target, "failure": failure & ~inside, "reached": inside}


class SystemEnv(ParamEnv):
    """``SystemEnv(system, dt=0.01, max_time=None, beta_schedule="constant")``: see the module docstring.

    Observation: the state, then β (float32, unbounded). The start state is uniform in the
    system's state box unless ``options={"state": ...}`` sets it. ``max_time`` defaults to the
    system's horizon.
    """

    metadata = {"render_modes": [], "render_fps": 50}
    #: β follows the schedule (or the adversary's channel), never the opponent's admitted inputs,
    #: so a filter plans against β as it is
    opponent_moves_beta = False

    def __init__(
        self,
        system: ControlAffineSystem,
        dt: float = 0.01,
        max_time: float | None = None,
        beta_schedule: str | BetaSchedule = "constant",
        render_mode: str | None = None,
    ):
        if not isinstance(system, ControlAffineSystem):
            raise TypeError(f"system must be a ControlAffineSystem, got {type(system).__name__}")
        self._setup(system, render_mode, dt, system.horizon if max_time is None else max_time)
        self.schedule = self._make_schedule(beta_schedule)
        self.reset_options = {"state": system.state_dim}
        self.action_space = actuator_box(system)
        size = system.state_dim + system.beta_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        self.state = np.zeros(system.state_dim)
        self.adversary_input = np.zeros(system.disturbance_dim)

    def safety_state(self) -> np.ndarray:
        """The state in the value function's coordinates (the system's canonical state)."""
        return self.system.canonical_state(self.state.copy())

    def set_adversary_input(self, disturbance: Any) -> None:
        """The disturbance (k,) of the next steps (saturated by the system's disturbance set)."""
        system = self.system
        if not system.has_disturbance:
            raise ValueError(f"{system.name} has no disturbance")
        values = np.asarray(disturbance, dtype=np.float64).reshape(-1)
        if values.shape != (system.disturbance_dim,) or not np.all(np.isfinite(values)):
            raise ValueError(f"the disturbance must be {system.disturbance_dim} finite numbers, got {disturbance!r}")
        self.adversary_input = values

    def _observe(self) -> np.ndarray:
        return np.concatenate([self.state, self.beta]).astype(np.float32)

    def _info(self, events: dict[str, Any], cost: float = 0.0) -> dict[str, Any]:
        return {
            "beta": self.beta.copy(),
            "cost": cost,
            "failure": bool(events["failure"]),
            "reached": bool(events["reached"]),
            "clearance": float(events["target"]),
            "state": self.state.copy(),
            "time": self.time,
        }

    def _reset(self, options: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        system = self.system
        state = self.np_random.uniform(system.state_low, system.state_high)
        self.state = system.wrap_state(np.asarray(options.get("state", state), dtype=np.float64))
        self.schedule.reset(self.np_random, self.max_time)
        self.beta = self.schedule(self.time)
        return self._observe(), self._info(problem_events(system, self.state, self.beta))

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        system = self.system
        control = system.control_set.project(action, self.state, self.beta)
        disturbance = None
        if system.has_disturbance:
            disturbance = system.disturbance_set.project(self.adversary_input, self.state, self.beta)
        self.state = system.euler_step(self.state, control, disturbance, self.beta, self.dt)
        self.steps += 1
        self.beta = self.schedule(self.time)
        events = problem_events(system, self.state, self.beta)
        terminated = bool(events["failure"] or events["reached"])
        truncated = bool(self.out_of_time and not terminated)
        return self._observe(), 0.0, terminated, truncated, self._info(events, 1.0 if events["failure"] else 0.0)
