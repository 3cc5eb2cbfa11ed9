"""The filter judges the action the env core applies, whatever action wrappers sit below it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import ClipAction, RecordEpisodeStatistics, RepeatAction, RescaleAction, TransformAction

import safe_envs  # noqa: F401
from filters import SafetyFilter, SafetyFilterWrapper


def air3d(vf, **kwargs):
    kwargs.setdefault("beta_schedule", "constant")
    kwargs.setdefault("value_function", vf)
    return gym.make("ParamAir3D-v0", **kwargs)


class DoubledTurnRate(gym.ActionWrapper):
    """A user's action wrapper with an inverse: the policy asks for half the turn rate it gets."""

    def __init__(self, env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(env.action_space.low / 2, env.action_space.high / 2, dtype=np.float32)

    def action(self, action):
        return np.asarray(action, dtype=np.float32) * 2

    def reverse_action(self, action):
        return np.asarray(action, dtype=np.float32) / 2


class NegatedTurnRate(gym.ActionWrapper):
    """A user's action wrapper without an inverse."""

    def action(self, action):
        return -np.asarray(action, dtype=np.float32)


class Bookkeeping(gym.Wrapper):
    """Overrides step but leaves the action alone."""

    def step(self, action):
        return self.env.step(action)


class DeclaredBookkeeping(Bookkeeping):
    """The same, declared to leave actions alone."""

    preserves_actions = True


def witness_state(vf, low_action: float, high_action: float) -> np.ndarray:
    """A relative state where the filter passes ``low_action`` but overrides ``high_action``."""
    env = air3d(vf)
    core = env.unwrapped
    safety = SafetyFilter(vf)
    safety.check_env(core)
    rng = np.random.default_rng(0)
    for _ in range(4_000):
        relative = rng.uniform([-1.0, -1.0, -np.pi], [1.0, 1.0, np.pi])
        env.reset(seed=0, options={"relative": relative})
        _, low = safety.filter([core], np.array([[low_action]]))
        _, high = safety.filter([core], np.array([[high_action]]))
        if not low["filter_active"][0] and high["filter_active"][0]:
            return relative
    raise AssertionError("no state separates the two actions")


def test_rescale_below_the_filter_is_judged_in_the_cores_units(vf):
    """The issue's case: the policy's 0.5 in [−1, 1] is 1.375 rad/s at the core. Read unscaled, 0.5 rad/s
    passes at this state; the core's 1.375 rad/s does not, so the filter must override."""
    inner = air3d(vf)
    high = float(inner.action_space.high[0])
    relative = witness_state(vf, 0.5, 0.5 * high)
    env = SafetyFilterWrapper(RescaleAction(inner, -1.0, 1.0), vf)
    assert env.action_space.high[0] == 1.0 and env.action_chain.names == ("RescaleAction",)
    env.reset(seed=0, options={"relative": relative})
    reference = SafetyFilter(vf)
    reference.check_env(env.unwrapped)
    core = env.unwrapped
    expected, _ = reference.filter([core], np.array([[0.5 * high]]))
    applies = core.system.control_set.project(expected[0], core.relative.copy(), np.array(core.beta))
    _, _, _, _, info = env.step(np.array([0.5], np.float32))
    assert info["filter_active"]
    np.testing.assert_allclose(info["applied_action"], expected[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(info["control"], applies, rtol=1e-6, atol=1e-6)
    assert -1.0 <= info["filtered_action"][0] <= 1.0


@pytest.mark.parametrize(
    "stack",
    [
        pytest.param(lambda env: RescaleAction(env, -1.0, 1.0), id="rescale-below"),
        pytest.param(ClipAction, id="clip-below"),
        pytest.param(DoubledTurnRate, id="custom-below"),
        pytest.param(lambda env: ClipAction(RescaleAction(env, -1.0, 1.0)), id="clip-over-rescale-below"),
        pytest.param(lambda env: RecordEpisodeStatistics(DeclaredBookkeeping(env)), id="passing-wrappers"),
    ],
)
def test_the_core_applies_the_action_the_filter_judged(vf, stack):
    """Random actions of an evader against the worst-case pursuer, many of them overridden: at every
    step the core's control is the filter's decision for the policy's action mapped to the core
    (saturated at the β-dependent turn-rate bound by the core, as the look-ahead's candidates are)."""
    env = SafetyFilterWrapper(stack(air3d(vf)), vf)
    core = env.unwrapped
    reference = SafetyFilter(vf)
    reference.check_env(core)
    rng = np.random.default_rng(1)
    low, high = np.maximum(env.action_space.low, -5.0), np.minimum(env.action_space.high, 5.0)
    overridden = 0
    for step in range(300):
        if step % 15 == 0:  # starts near the tube, where the filter must act
            env.reset(seed=step, options={"relative": rng.uniform([-0.6, -0.6, -np.pi], [0.6, 0.6, np.pi])})
        action = rng.uniform(low, high).astype(np.float32)
        expected, _ = reference.filter([core], env.action_chain.to_core(action)[None])
        applies = core.system.control_set.project(expected[0], core.relative.copy(), np.array(core.beta))
        _, _, terminated, truncated, info = env.step(action)
        np.testing.assert_allclose(info["applied_action"], expected[0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(info["control"], applies, rtol=1e-6, atol=1e-6)
        overridden += info["filter_active"]
        if terminated or truncated:
            env.reset()
    assert overridden >= 20


def test_rescale_above_the_filter_sees_the_filter_in_core_units(vf):
    env = RescaleAction(SafetyFilterWrapper(air3d(vf, pursuer="random"), vf), -1.0, 1.0)
    env.reset(seed=2)
    high = float(env.unwrapped.action_space.high[0])
    for action in np.linspace(-1.0, 1.0, 41, dtype=np.float32):
        _, _, terminated, truncated, info = env.step(np.array([action]))
        np.testing.assert_allclose(info["policy_action"], action * high, rtol=1e-6)
        if terminated or truncated:
            env.reset()


@pytest.mark.parametrize(
    ("stack", "message"),
    [
        (NegatedTurnRate, "NegatedTurnRate sits between the safety filter and the env and transforms actions"),
        (lambda env: TransformAction(env, lambda a: a * 0.5, env.action_space), "TransformAction sits between"),
        (lambda env: RepeatAction(env, 4), "RepeatAction .* holds or repeats actions"),
        (Bookkeeping, "Bookkeeping .* overrides step\\(\\).*preserves_actions = True"),
    ],
)
def test_wrappers_the_filter_cannot_follow_are_refused_by_name(vf, stack, message):
    with pytest.raises(ValueError, match=message):
        SafetyFilterWrapper(stack(air3d(vf)), vf)


def test_the_filters_settings_are_one_frozen_object(vf):
    from filters.guard.config import FilterConfig

    config = FilterConfig(mode="nominal", nominal_beta=[0.25])
    env = SafetyFilterWrapper(air3d(vf), vf, config, threshold=0.02)
    assert env.config == FilterConfig(mode="nominal", nominal_beta=(0.25,), threshold=0.02)
    assert env.safety_filter.mode == "nominal" and env.threshold == 0.02
    with pytest.raises(TypeError, match="unknown filter option.*modus"):
        SafetyFilterWrapper(air3d(vf), vf, modus="nominal")
    with pytest.raises(AttributeError):
        config.mode = "adaptive"
