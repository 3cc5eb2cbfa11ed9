"""ParamRocketLanding-v0: API conformance, free fall, saturation, events, schedules, rendering."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.envs.rocket_landing import ParamRocketLandingEnv

torch.set_num_threads(1)

G = 9.81
DT = 0.01


def test_passes_gymnasium_and_sb3_checkers():
    env = gym.make("ParamRocketLanding-v0")
    check_env(env.unwrapped, skip_render_check=False)
    sb3_check_env(env.unwrapped)
    env.close()


def test_seeded_reset_is_reproducible_and_seeds_differ():
    env = ParamRocketLandingEnv()
    first, info_a = env.reset(seed=11)
    again, info_b = env.reset(seed=11)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    other, _ = env.reset(seed=12)
    assert not np.allclose(first, other)


def test_random_start_is_in_the_documented_box():
    env = ParamRocketLandingEnv()
    low = np.array([-60.0, 40.0, -0.2, -10.0, -20.0, -0.5])
    high = np.array([60.0, 100.0, 0.2, 10.0, 0.0, 0.5])
    starts = np.stack([env.reset(seed=seed)[1]["state"] for seed in range(40)])
    assert np.all(starts >= low) and np.all(starts <= high)
    assert np.all(starts.std(axis=0) > 0.1 * (high - low) / math.sqrt(12))  # actually spread over the box


def test_free_fall_follows_the_parabola_up_to_euler_error():
    env = ParamRocketLandingEnv(beta_schedule="constant", dt=DT)
    z0, vz0 = 120.0, 5.0
    env.reset(seed=0, options={"state": (80.0, z0, 0.1, 0.0, vz0, 0.0)})
    for k in range(1, 101):
        _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
        t = k * DT
        assert info["time"] == pytest.approx(t)
        exact = z0 + vz0 * t - G * t**2 / 2
        # Explicit Euler lags the parabola by exactly g·t·dt/2.
        assert info["state"][1] == pytest.approx(exact + G * t * DT / 2, abs=1e-9)
        assert abs(info["state"][1] - exact) <= G * t * DT / 2 + 1e-9
        assert info["state"][4] == pytest.approx(vz0 - G * t, abs=1e-9)
        np.testing.assert_allclose(info["state"][[0, 2, 3, 5]], [80.0, 0.1, 0.0, 0.0])
        assert not terminated


@pytest.mark.parametrize(
    "action, applied",
    [
        ((250.0, 250.0), (250 / math.sqrt(2), 250 / math.sqrt(2))),
        ((0.0, -250.0), (0.0, -250.0)),
        ((100.0, 50.0), (100.0, 50.0)),
        ((-200.0, 200.0), (-250 / math.sqrt(2), 250 / math.sqrt(2))),
    ],
)
def test_thrust_is_saturated_to_the_disk(action, applied):
    env = ParamRocketLandingEnv(beta_schedule="constant", dt=DT)
    env.reset(seed=0, options={"state": (0.0, 100.0, 0.0, 0.0, 0.0, 0.0)})
    _, _, _, _, info = env.step(np.array(action, np.float32))
    np.testing.assert_allclose(info["control"], applied, rtol=1e-6)
    assert np.linalg.norm(info["control"]) <= 250 + 1e-9
    u1, u2 = applied  # at θ = 0: ÿ = u1, z̈ = u2 − g, θ̈ = 0.3 u1
    np.testing.assert_allclose(info["state"][3:], DT * np.array([u1, u2 - G, 0.3 * u1]), rtol=1e-6, atol=1e-9)


def test_start_on_the_pad_reports_landed_and_terminates_with_bonus():
    env = ParamRocketLandingEnv(beta_schedule="constant")
    _, info = env.reset(seed=0, options={"state": (15.0, 10.0, 0.0, 0.0, 0.0, 0.0)})
    assert info["landed"] and not info["crash"] and info["distance"] == 0.0
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated and info["landed"] and info["cost"] == 0.0
    assert reward == pytest.approx(10.0)
    _, off = env.reset(seed=0, options={"state": (25.0, 10.0, 0.0, 0.0, 0.0, 0.0)})
    assert not off["landed"] and off["distance"] == pytest.approx(5.0)


def test_ground_contact_beside_the_pad_is_a_crash():
    env = ParamRocketLandingEnv(beta_schedule="constant")
    env.reset(seed=0, options={"state": (60.0, 1.0, 0.0, 0.0, -150.0, 0.0)})
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["crash"] and not info["landed"] and info["cost"] == 1.0
    assert reward < -9


def test_leaving_the_box_is_a_crash():
    env = ParamRocketLandingEnv(beta_schedule="constant")
    env.reset(seed=0, options={"state": (199.0, 100.0, 0.0, 200.0, 0.0, 0.0)})
    _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["crash"] and info["cost"] == 1.0


def test_descending_towards_the_pad_is_rewarded():
    env = ParamRocketLandingEnv(beta_schedule="constant")
    env.reset(seed=0, options={"state": (0.0, 60.0, 0.0, 0.0, -10.0, 0.0)})
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert not terminated and reward > 0
    assert reward == pytest.approx(0.1 * (40.0 - info["distance"]))


def test_drift_schedule_values_and_landing_on_the_moving_pad():
    env = gym.make("ParamRocketLanding-v0", beta_schedule="drift", max_time=1.5)
    _, info = env.reset(seed=0, options={"state": (30.0, 60.0, 0.0, 0.0, -10.0, 0.0)})
    drift = lambda t: np.clip(-10 * (math.tanh(7 * (t - 0.5)) + 1) + 0.5 * math.sin(20 * math.pi * t), -20, 20)
    assert info["beta"][0] == pytest.approx(drift(0.0))
    betas = [info["beta"][0]]
    for k in range(1, 151):
        _, _, terminated, truncated, info = env.step(np.array([0.0, G], np.float32))  # hover
        assert info["beta"][0] == pytest.approx(drift(k * DT), abs=1e-12)
        betas.append(info["beta"][0])
        if terminated or truncated:
            break
    assert truncated and not terminated and k == 150
    assert betas[50] == pytest.approx(-10.0, abs=1e-9)  # the slide's midpoint at t = 0.5
    assert min(betas) == -20.0  # clipped at the bound near the end of the slide
    assert info["time"] == pytest.approx(1.5)


def test_episode_ends_at_the_landing_deadline_and_the_filter_horizon_counts_down_to_it():
    env = ParamRocketLandingEnv(beta_schedule="constant")
    env.reset(seed=0, options={"state": (0.0, 100.0, 0.0, 0.0, 0.0, 0.0)})
    assert env.safety_horizon == pytest.approx(1.0)
    for step in range(1, 101):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, G], np.float32))  # hover
        assert env.safety_horizon == pytest.approx(max(0.0, 1.0 - step * DT))
        assert info["missed"] == truncated
        if truncated:
            break
    assert step == 100 and not terminated and info["missed"] and not info["landed"]
    assert reward < -9  # the miss costs as much as a crash
    with pytest.raises(ValueError, match="landing_deadline"):
        ParamRocketLandingEnv(landing_deadline=2.0)


def test_default_schedule_is_random_per_episode():
    env = ParamRocketLandingEnv()
    starts = {round(float(env.reset(seed=seed)[1]["beta"][0]), 6) for seed in range(12)}
    assert len(starts) > 3
    assert all(-20 <= beta <= 20 for beta in starts)


def test_safety_state_is_the_state():
    env = ParamRocketLandingEnv()
    _, info = env.reset(seed=5)
    np.testing.assert_array_equal(env.safety_state(), info["state"])
    assert env.safety_state().shape == (6,)
    np.testing.assert_array_equal(env.nominal_beta, [0.0])


def test_rgb_render_shape():
    env = ParamRocketLandingEnv(render_mode="rgb_array", beta_schedule="drift")
    env.reset(seed=0, options={"state": (30.0, 60.0, 0.0, 0.0, -10.0, 0.0)})
    env.step(np.array([0.0, 200.0], np.float32))
    frame = env.render()
    assert frame.shape == (420, 720, 3) and frame.dtype == np.uint8
    green = (frame[..., 1] > 120) & (frame[..., 0] < 80) & (frame[..., 2] < 80)
    assert green.any()  # the pad
    env.close()
