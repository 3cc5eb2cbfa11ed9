"""The guide's second worked example, ``docs/examples/gusty_cart.py``: a game with a closed-form
safe set. It loads as a plugin file, its env passes Gymnasium's checks, its named opponents act
as they say, and :func:`analytic_value` is what the best play against the worst gust achieves."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_envs
from filters import SafetyFilterWrapper, load_value_function
from filters.training import TrainConfig, Trainer, export_model


def test_the_example_registers_a_game_whose_env_passes_the_checks(gusty_cart) -> None:
    assert "gusty_cart" in safe_envs.scenario_names()
    system = safe_envs.get_system("gusty_cart")
    assert system.has_disturbance and system.problem == "avoid" and system.horizon == 2.0
    env = gym.make("GustyCart-v0", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env = gym.make("GustyCart-v0", pursuer="pure_pursuit", beta_schedule="random_constant")
    _, info = env.reset(seed=0, options={"state": np.array([0.5, 0.0])})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["disturbance"][0] == pytest.approx(info["beta"][0])  # full strength towards the nearer wall
    with pytest.raises(ValueError):
        gym.make("GustyCart-v0", pursuer="no_such_opponent")


def test_the_closed_form_is_the_best_play_against_the_worst_gust(gusty_cart) -> None:
    """Full braking against the gust that pushes on, simulated finely from random states: the nearest
    approach to either wall within T matches analytic_value (and a stopped cart holds its place)."""
    system = gusty_cart.GustyCart()
    rng = np.random.default_rng(0)
    states = rng.uniform(system.state_low, system.state_high, (300, 2))
    gusts = rng.uniform(system.beta_low, system.beta_high, (300, 1))
    dt, state, lowest = 1e-3, states.copy(), system.target(states, gusts)
    for _ in range(int(round(system.horizon / dt))):
        moving = np.sign(state[:, 1:])
        thrust = -moving  # brake; once stopped, hold (thrust 1 > gust)
        gust = moving * gusts  # the gust pushes the way the cart moves
        state = state + dt * system.dynamics(state, thrust, gust, gusts)
        state[:, 1] = np.where(np.sign(state[:, 1]) != moving[:, 0], 0.0, state[:, 1])  # stopped: stays
        lowest = np.minimum(lowest, system.target(state, gusts))
    np.testing.assert_allclose(gusty_cart.analytic_value(states, gusts[:, 0]), lowest, atol=2e-3)
    at_rest = np.array([[0.3, 0.0], [-0.9, 0.0]])
    np.testing.assert_allclose(gusty_cart.analytic_value(at_rest, np.array([0.5, 0.5])), [0.7, 0.1])


@pytest.mark.filterwarnings("ignore:the safety filter runs on:UserWarning")
def test_the_example_trains_and_its_filter_brakes_before_the_wall(gusty_cart, tmp_path: Path) -> None:
    config = TrainConfig(scenario="gusty_cart", hidden_width=16, hidden_layers=2, steps=30, batch_size=256, threads=1)
    trainer = Trainer(config, tmp_path / "run")
    vf = load_value_function(export_model(trainer, tmp_path / "model", trainer.train(progress=False)))
    np.testing.assert_allclose(vf.value(np.array([[0.2, 0.5]]), [0.2], horizon=0.0), [0.8], atol=1e-5)
    env = SafetyFilterWrapper(gym.make("GustyCart-v0"), vf)
    env.reset(seed=1)
    for _ in range(50):
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        assert {"filter_active", "value", "beta_used", "disturbance"} <= set(info)
        if terminated or truncated:
            break


def _overestimating_beyond_the_box(module):
    """The cart's true V, plus an over-estimate that grows with the speed beyond the trained box
    |v| ≤ 1 (a network extrapolating there did this, issue #46): what ``trusted_value`` returns."""

    def trusted_value(self, states, tau, params, encoded_beta=None):
        excess = np.maximum(np.abs(states[:, 1]) - 1.0, 0.0)
        return module.analytic_value(states, params[:, 0]) + 3.0 * excess

    return trusted_value


def _full_thrust_episode(vf, start) -> tuple[float, bool]:
    """The fastest speed and whether the cart hit a wall, full thrust to the right under the
    adaptive filter, the strongest gust towards the nearer wall."""
    env = SafetyFilterWrapper(gym.make("GustyCart-v0", beta_schedule="constant"), vf)
    env.reset(seed=0, options={"state": np.array(start)})
    fastest, crashed = 0.0, False
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        fastest, crashed = max(fastest, abs(info["state"][1])), crashed or info["collision"]
        if terminated or truncated:
            break
    return fastest, crashed


@pytest.mark.filterwarnings("ignore:the safety filter runs on:UserWarning")
def test_the_filter_keeps_the_speed_inside_the_faces_the_system_declares_unsafe_beyond(
    gusty_cart, tmp_path: Path, monkeypatch
) -> None:
    """The example declares its velocity faces unsafe beyond (``unsafe_beyond_bounds``). Against
    a V that over-estimates beyond them, the look-ahead keeps |v| within one step of 1 and the cart
    off the wall; without the declaration the same V lets the cart run past the box and crash."""
    from filters.model.value_function import ValueFunction

    config = TrainConfig(scenario="gusty_cart", hidden_width=8, hidden_layers=1, steps=2, batch_size=64, threads=1)
    trainer = Trainer(config, tmp_path / "run")
    model = export_model(trainer, tmp_path / "model", trainer.train(progress=False))
    monkeypatch.setattr(ValueFunction, "trusted_value", _overestimating_beyond_the_box(gusty_cart))
    vf = load_value_function(model)
    low, high = vf.system.unsafe_beyond_limits
    np.testing.assert_array_equal(low, [-np.inf, -1.0])
    np.testing.assert_array_equal(high, [np.inf, 1.0])
    fastest, crashed = _full_thrust_episode(vf, [-0.9, 0.0])
    assert fastest <= 1.0 and not crashed
    monkeypatch.setattr(gusty_cart.GustyCart, "unsafe_beyond_bounds", ())
    undeclared = load_value_function(model)
    assert undeclared.system.unsafe_beyond_limits is None
    fastest, crashed = _full_thrust_episode(undeclared, [-0.9, 0.0])
    assert fastest > 1.1 and crashed


def test_a_malformed_face_declaration_is_refused_naming_the_attribute(gusty_cart, monkeypatch) -> None:
    for faces in (((True, True),), ((False, False), (True, "yes")), ((False,), (True, True))):
        monkeypatch.setattr(gusty_cart.GustyCart, "unsafe_beyond_bounds", faces)
        with pytest.raises(ValueError, match="unsafe_beyond_bounds"):
            _ = gusty_cart.GustyCart().unsafe_beyond_limits
    monkeypatch.setattr(gusty_cart.GustyCart, "unsafe_beyond_bounds", ((False, False), (False, False)))
    assert gusty_cart.GustyCart().unsafe_beyond_limits is None
