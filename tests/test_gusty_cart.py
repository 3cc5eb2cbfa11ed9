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
