"""The shared core of the parameter-conditioned environments, and what they offer the safety filter.

:class:`ParamEnv` holds what every env of the package does the same way: render-mode checks,
one clock (``time = steps · dt``), the β schedule, checked ``reset(options=…)`` and actions,
render-on-"human", and a pygame screen that survives ``close()`` and reopens. A concrete env
keeps only its dynamics glue, reward, events and drawing (``_reset``, ``_step``, ``_draw``).

The safety interface (:class:`SafetyInterfaceMixin`): the filter needs, from ``env.unwrapped``,
the system description, the true and nominal β, the state in the value function's coordinates,
and the action to apply when it overrides the policy. Environments whose action *is* the
system's control keep the defaults; the human–robot env, whose value function describes the
human rather than the robot, overrides the hooks.

The info contract: every step's ``info`` has ``cost`` (1.0 on a failure step), ``clearance``
(the signed distance to failure in the env's own units, ≤ 0 at failure), ``beta``, ``state``,
``time`` and the env's boolean event flags (its scenario's failure and success keys among them).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.deprecation import renamed_attribute, renamed_method
from safe_envs.opponents import Opponent, ValueFunctionOpponent
from safe_envs.rendering import close_screen, ensure_screen, import_pygame, present, warn_no_render_mode
from safe_envs.schedules import BetaSchedule, make_schedule
from safe_envs.systems.base import ControlAffineSystem


class SafetyInterfaceMixin:
    """Default safety interface; an env sets ``self.system`` and keeps ``self.beta`` current."""

    system: ControlAffineSystem
    beta: np.ndarray
    nominal_beta: np.ndarray
    #: time-to-go at which the filter queries V (None: the model's horizon)
    safety_horizon: float | None = None
    #: subtracted from V before comparing with the threshold (e.g. a collision radius)
    safety_offset: float = 0.0
    #: whether the env's action is the system's control, so that a CBF constraint applies to it
    action_is_control: bool = True
    #: whether the filter keeps out of the tube {V ≤ 0} (None: yes for avoid problems, no for reach)
    tube_is_unsafe: bool | None = None
    #: added to the filter's default threshold where the tube ignores the agent's own dynamics
    reaction_margin: float = 0.0
    #: whether the opponent may move β by its own admitted inputs (a filter then plans against the
    #: β it can reach); False where β follows a schedule or an adversary's channel alone
    opponent_moves_beta: bool = True
    #: where the tube describes something else than the agent (the human–robot env's human), the
    #: agent's own motion (:class:`safe_envs.motion.MotionModel`) for the filter's trajectory check
    motion_model: Any = None

    def safety_state(self) -> np.ndarray:
        """The state in the value function's coordinates, shape (n,)."""
        raise NotImplementedError

    def motion_state(self) -> np.ndarray:
        """The agent's own state, from which ``motion_model`` predicts (envs that set one)."""
        raise NotImplementedError

    def nominal_filter_beta(self) -> np.ndarray:
        """The β a *nominal* filter assumes now: the nominal β by default (the human–robot env's
        follows the human's position, with the confidence frozen)."""
        return np.array(self.nominal_beta, dtype=np.float64)

    nominal_params = renamed_method("nominal_params", "nominal_filter_beta")  # 0.1's name, removed in 0.3

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Map the system's control to the env's action (identity by default)."""
        return np.asarray(control, dtype=np.float32).reshape(self.action_space.shape)

    def action_from_gradient(self, gradient: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The safe action implied by ∇V at the current state: the optimal control by default."""
        state = self.safety_state()
        control = self.system.optimal_control(state, gradient, np.asarray(params, dtype=np.float64))
        return np.clip(self.control_to_action(control), self.action_space.low, self.action_space.high)


def _positive_finite(name: str, value: Any) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return number


def check_flag(name: str, value: Any) -> bool:
    """An env's on/off argument ``name`` as a bool; a value that is not a bool (``"yes"``, 1) is a
    ValueError, so that a typo cannot switch a behaviour on by truthiness."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


class ParamEnv(gym.Env, SafetyInterfaceMixin):
    """Base of the package's envs: clock, β schedule, checked options and actions, rendering.

    A subclass sets ``system`` (through :meth:`_setup`), its spaces and ``reset_options`` (option
    name → vector length, 0 for a scalar), and implements ``_reset(options)`` → (obs, info),
    ``_step(action)`` → (obs, reward, terminated, truncated, info) and ``_draw(pygame, gfxdraw)``
    → a surface of ``screen_size``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    #: reset options the env understands: name → vector length (0: a scalar) or array shape
    reset_options: Mapping[str, int | tuple[int, ...]] = {}
    #: where a reset option's entries may lie: name → (low, high), broadcast to its shape
    reset_option_bounds: Mapping[str, tuple[Any, Any]] = {}
    screen_size: tuple[int, int] = (500, 500)

    def _setup(
        self,
        system: ControlAffineSystem,
        render_mode: str | None,
        dt: float,
        max_time: float,
    ) -> None:
        """Check and store what every env has: the system, render mode, step and episode length."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; expected one of {self.metadata['render_modes']}")
        self.system = system
        self.render_mode = render_mode
        self.dt = _positive_finite("dt", dt)
        self.max_time = _positive_finite("max_time", max_time)
        if self.max_time < self.dt:
            raise ValueError(f"max_time ({self.max_time:g} s) is shorter than one step dt ({self.dt:g} s)")
        self.max_steps = int(round(self.max_time / self.dt))
        self.steps = 0
        self.nominal_beta = np.array(system.nominal_beta, dtype=np.float64)
        self.beta = self.nominal_beta.copy()
        self.screen = None
        self.clock = None
        self._fonts: dict[int, Any] = {}

    def _make_schedule(
        self,
        beta_schedule: str | BetaSchedule,
        named: dict[str, Callable[[float], np.ndarray]] | None = None,
        low: np.ndarray | None = None,
        high: np.ndarray | None = None,
        nominal: np.ndarray | None = None,
    ) -> BetaSchedule:
        """The episode's schedule (β's bounds and nominal value by default)."""
        return make_schedule(
            beta_schedule,
            self.system.beta_low if low is None else low,
            self.system.beta_high if high is None else high,
            self.nominal_beta if nominal is None else nominal,
            named=named,
        )

    def _make_opponent(
        self,
        pursuer: str | Opponent | None,
        value_function: Any,
        named: dict[str, Callable[[], Opponent]],
        horizon: float | None = None,
    ) -> Opponent:
        """The opponent from a name or an object: ``"worst_case"`` needs a value function, and
        None picks it when one is given, else ``"pure_pursuit"``."""
        if pursuer is None:
            pursuer = "worst_case" if value_function is not None else "pure_pursuit"
        if isinstance(pursuer, str):
            if pursuer == "worst_case":
                if value_function is None:
                    raise ValueError(
                        "pursuer='worst_case' plays the value function's d*: pass value_function=... "
                        f"(a filters.ValueFunction), or pick one of {sorted(named)}"
                    )
                if "pure_pursuit" not in named:
                    raise ValueError(
                        "pursuer='worst_case' falls back to the env's 'pure_pursuit' opponent outside the model's "
                        f"box, and this env names none (its opponents: {sorted(named)}); add one under that name"
                    )
                return ValueFunctionOpponent(value_function, named["pure_pursuit"](), horizon)
            if pursuer not in named:
                raise ValueError(f"unknown pursuer {pursuer!r}; expected one of {['worst_case', *sorted(named)]}")
            return named[pursuer]()
        if not isinstance(pursuer, Opponent):
            raise TypeError(f"pursuer must be a name or an Opponent (reset, act), got {pursuer!r}")
        return pursuer

    @property
    def opponent_mode(self) -> str:
        """The opponent's kind: ``"worst_case"`` for a value-function opponent, else its class name."""
        opponent = getattr(self, "opponent", None)
        return "worst_case" if isinstance(opponent, ValueFunctionOpponent) else type(opponent).__name__

    pursuer_mode = renamed_attribute("pursuer_mode", "opponent_mode")  # 0.1's name, removed in 0.3

    # ----- the clock --------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time, steps · dt (one clock for every env)."""
        return self.steps * self.dt

    @property
    def out_of_time(self) -> bool:
        """Whether the episode has run its ``max_time``."""
        return self.steps >= self.max_steps

    # ----- checked input ----------------------------------------------------------------
    def option_vector(self, options: Mapping[str, Any], key: str) -> np.ndarray | float:
        """A reset option as a finite float array of its declared shape (a float for scalars)."""
        size = self.reset_options[key]
        try:
            value = np.asarray(options[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"reset option {key!r} must be numeric, got {options[key]!r}") from None
        expected = tuple(size) if isinstance(size, tuple) else (() if size == 0 else (size,))
        if value.shape != expected:
            raise ValueError(f"reset option {key!r} must have shape {expected}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"reset option {key!r} contains NaN or infinite values: {value}")
        if key in self.reset_option_bounds:
            low, high = (
                np.broadcast_to(np.asarray(b, dtype=np.float64), value.shape) for b in self.reset_option_bounds[key]
            )
            outside = (value < low) | (value > high)
            if np.any(outside):
                index = np.argwhere(outside)[0]
                raise ValueError(
                    f"reset option {key!r} has {value[tuple(index)]:g} at {tuple(int(i) for i in index)}, outside "
                    f"[{low[tuple(index)]:g}, {high[tuple(index)]:g}] (the region this env simulates)"
                )
        return float(value) if expected == () else value.copy()

    def _check_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise TypeError(f"reset options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(self.reset_options)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; this env takes {sorted(self.reset_options)}")
        return {key: self.option_vector(options, key) for key in options}

    def _check_action(self, action: Any) -> np.ndarray:
        try:
            values = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be numeric with shape {self.action_space.shape}, got {action!r}") from None
        if values.size != self.action_space.shape[0]:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {values.shape}")
        values = values.reshape(self.action_space.shape)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"action contains NaN or infinite values: {values}")
        return values

    # ----- Gymnasium API ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: checked options, clock at zero, the subclass's initial state."""
        super().reset(seed=seed)
        options = self._check_options(options)
        self.steps = 0
        observation, info = self._reset(options)
        if self.render_mode == "human":
            self.render()
        return observation, info

    def step(self, action: Any):
        """One step of the subclass's dynamics with a checked action."""
        result = self._step(self._check_action(action))
        if self.render_mode == "human":
            self.render()
        return result

    def _reset(self, options: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        raise NotImplementedError

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        raise NotImplementedError

    # ----- rendering --------------------------------------------------------------------
    def font(self, size: int) -> Any:
        """A pygame font, cached until pygame's font module is shut down (by any env's close)."""
        import pygame

        if not pygame.font.get_init():
            pygame.font.init()
            self._fonts.clear()
        if size not in self._fonts:
            self._fonts[size] = pygame.font.Font(None, size)
        return self._fonts[size]

    def render(self) -> np.ndarray | None:
        """The current frame: an RGB array ("rgb_array") or a window update ("human")."""
        if self.render_mode is None:
            warn_no_render_mode(self, "render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        pygame, gfxdraw = import_pygame("pygame>=2.5")
        if self.render_mode == "human" and self.screen is not None and not pygame.display.get_init():
            self.screen = None  # another env's close() shut the display down: reopen
        ensure_screen(self, *self.screen_size, always_init_display=True)
        return present(self, self._draw(pygame, gfxdraw))

    def _draw(self, pygame: Any, gfxdraw: Any) -> Any:
        raise NotImplementedError

    def close(self) -> None:
        """Close the window; a later ``render()`` opens a new one."""
        close_screen(self)
        self.clock = None
        self._fonts = {}
