"""The path an action takes from a safety filter's wrapper down to the env core.

The filter decides in the units of the core (``env.unwrapped``), the policy acts in the units of
the env the wrapper wraps, and between them may sit other wrappers. :func:`action_chain` reads that
stack once, at construction, and returns the maps that make the filter judge exactly the action the
core will apply:

- wrappers that leave actions alone pass (observation and reward wrappers, Gymnasium's bookkeeping
  wrappers, and any wrapper class that sets ``preserves_actions = True``);
- ``RescaleAction`` and ``ClipAction`` are composed: the policy's action is mapped down to the
  core's units with the wrapper's own function before the check, and a safe action is mapped back
  up through the inverse;
- an ``ActionWrapper`` of the user's composes the same way when it defines ``reverse_action``;
- every other wrapper that can change the action, or how long it is held (``RepeatAction``,
  frame skipping), is refused with an error that names it and says to place it above the filter.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np

__all__ = ["ActionChain", "action_chain"]

# Gymnasium wrappers that override ``step`` without touching the action or how long it is held
_ACTION_PRESERVING = (
    gym.wrappers.TimeLimit,
    gym.wrappers.OrderEnforcing,
    gym.wrappers.PassiveEnvChecker,
    gym.wrappers.RecordEpisodeStatistics,
    gym.wrappers.RecordVideo,
    gym.wrappers.RenderCollection,
    gym.wrappers.HumanRendering,
    gym.wrappers.Autoreset,
    gym.wrappers.NormalizeReward,
    gym.wrappers.FrameStackObservation,
    gym.wrappers.TimeAwareObservation,
)
_PLAIN_STEPS = (gym.Wrapper.step, gym.ObservationWrapper.step, gym.RewardWrapper.step)
# wrappers that hold an action for several core steps: the filter's look-ahead assumes one step
_HOLDING = ("RepeatAction", "MaxAndSkipObservation", "AtariPreprocessing", "StickyAction")


@dataclasses.dataclass(frozen=True)
class _Layer:
    name: str
    down: Callable[[np.ndarray], np.ndarray]  # this wrapper's action → the inner env's action
    up: Callable[[np.ndarray], np.ndarray]  # the inner env's action → this wrapper's action


@dataclasses.dataclass(frozen=True)
class ActionChain:
    """The action-transforming wrappers between a filter and the core, outermost first."""

    layers: tuple[_Layer, ...] = ()

    @property
    def is_identity(self) -> bool:
        """Whether the policy already acts in the core's units (no transforming wrapper between)."""
        return not self.layers

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(layer.name for layer in self.layers)

    def to_core(self, action: np.ndarray) -> np.ndarray:
        """The core's action for the policy's ``action``: each wrapper's own map, outermost first."""
        for layer in self.layers:
            action = layer.down(action)
        return action

    def from_core(self, core_action: np.ndarray) -> np.ndarray:
        """An action in the policy's units that the wrappers map to ``core_action`` (innermost first)."""
        for layer in reversed(self.layers):
            core_action = layer.up(core_action)
        return core_action


def action_chain(env: gym.Env) -> ActionChain:
    """Read the wrappers from ``env`` down to ``env.unwrapped``; refuse one the filter cannot follow."""
    layers = []
    while isinstance(env, gym.Wrapper):
        layer = _layer(env)
        if layer is not None:
            layers.append(layer)
        env = env.env
    return ActionChain(tuple(layers))


def _layer(wrapper: gym.Wrapper) -> _Layer | None:
    """The maps of one wrapper, None where it leaves actions alone; a ValueError where it is not followed."""
    cls, name = type(wrapper), type(wrapper).__name__
    if getattr(cls, "preserves_actions", False) is True:
        return None
    if name in _HOLDING:
        raise ValueError(
            f"{name} sits between the safety filter and the env: it holds or repeats actions over several env "
            f"steps, which changes the filter's time step. Place it above the filter: "
            f"{name}(SafetyFilterWrapper(env, value_function), ...)"
        )
    if isinstance(wrapper, gym.wrappers.RescaleAction):
        return _rescale_layer(wrapper)
    if isinstance(wrapper, gym.wrappers.ClipAction):
        low, high = wrapper.env.action_space.low, wrapper.env.action_space.high
        return _Layer(name, wrapper.action, lambda action: np.clip(action, low, high))
    if isinstance(wrapper, gym.ActionWrapper):
        reverse = getattr(wrapper, "reverse_action", None)
        if callable(reverse) and not isinstance(wrapper, gym.wrappers.TransformAction):
            return _Layer(name, wrapper.action, reverse)
        raise ValueError(
            f"{name} sits between the safety filter and the env and transforms actions, so the filter would judge "
            f"another action than the env applies. Place it above the filter: "
            f"{name}(SafetyFilterWrapper(env, value_function), ...), or give it a reverse_action(action) method that "
            f"maps the inner env's action back to its own"
        )
    if isinstance(wrapper, _ACTION_PRESERVING) or cls.step in _PLAIN_STEPS:
        return None
    raise ValueError(
        f"{name} sits between the safety filter and the env and overrides step(), so it may change the action or "
        f"how long it is held. Place it above the filter: {name}(SafetyFilterWrapper(env, value_function), ...), "
        f"or, if it passes every action on unchanged for one env step, set preserves_actions = True on {name}"
    )


def _rescale_layer(wrapper: gym.wrappers.RescaleAction) -> _Layer:
    """RescaleAction maps [a, b] affinely onto the inner box [low, high]: its own map down, the inverse up."""
    outer, inner = wrapper.action_space, wrapper.env.action_space
    a, b = outer.low.astype(np.float64), outer.high.astype(np.float64)
    low, high = inner.low.astype(np.float64), inner.high.astype(np.float64)
    scale = (b - a) / (high - low)

    def up(action: np.ndarray) -> np.ndarray:
        return np.clip(a + (np.asarray(action, dtype=np.float64) - low) * scale, a, b).astype(outer.dtype)

    return _Layer(type(wrapper).__name__, wrapper.action, up)
