"""ParamAir3D-v0: API conformance, saturation, kinematic consistency, schedules, events, rendering."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401  (registers the envs)
from filters.model.value_function import ValueFunction
from filters.training import TrainConfig, build_network
from safe_envs import get_system
from safe_envs.envs.air3d import ParamAir3DEnv, heading_controller
from safe_envs.schedules import FunctionSchedule

torch.set_num_threads(1)

DT = 0.0025
SPEED = 0.75


@pytest.fixture(scope="module")
def value_function():
    """A small untrained air3d network: a valid value function for API and wiring checks."""
    torch.manual_seed(0)
    system = get_system("air3d")
    network = build_network(system, TrainConfig(scenario="air3d", hidden_width=16, hidden_layers=2))
    return ValueFunction(network, metadata={})


def fixed_beta(value):
    system = get_system("air3d")
    return FunctionSchedule(system.beta_low, system.beta_high, system.nominal_beta, lambda t: [value])


def relative_from_absolute(evader, pursuer):
    xe, ye, te = evader
    xp, yp, tp = pursuer
    dx, dy = xp - xe, yp - ye
    x3 = (tp - te + math.pi) % (2 * math.pi) - math.pi
    return np.array([math.cos(te) * dx + math.sin(te) * dy, -math.sin(te) * dx + math.cos(te) * dy, x3])


def angle_diff(a, b):
    return (a - b + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("pursuer", ["worst_case", "pure_pursuit", "random"])
def test_passes_gymnasium_and_sb3_checkers(pursuer, value_function):
    env = gym.make("ParamAir3D-v0", pursuer=pursuer, value_function=value_function)
    check_env(env.unwrapped, skip_render_check=False)
    sb3_check_env(env.unwrapped)
    env.close()


def test_seeded_reset_is_reproducible_and_seeds_differ():
    env = ParamAir3DEnv(pursuer="random")
    first, info_a = env.reset(seed=7)
    steps_a = [env.step(np.array([1.0], np.float32))[0] for _ in range(5)]
    again, info_b = env.reset(seed=7)
    steps_b = [env.step(np.array([1.0], np.float32))[0] for _ in range(5)]
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(np.stack(steps_a), np.stack(steps_b))
    np.testing.assert_array_equal(info_a["beta"], info_b["beta"])
    other, _ = env.reset(seed=8)
    assert not np.allclose(first, other)


def test_random_start_is_in_the_documented_region():
    env = ParamAir3DEnv(pursuer="random")
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        assert 0.4 - 1e-12 <= info["distance"] <= 1.0 + 1e-12
        assert np.all(np.abs(info["evader"][:2]) <= 0.5)
        assert not info["collision"] and info["cost"] == 0.0


@pytest.mark.parametrize(
    "beta, action, expected_rate",
    [(-1.5, 5.5, 2.5), (-1.5, -5.5, -2.5), (1.0, 5.5, 5.0), (1.0, 3.0, 3.0), (1.5, -5.5, -5.5)],
)
def test_action_is_saturated_at_the_current_bound(beta, action, expected_rate):
    env = ParamAir3DEnv(beta_schedule=fixed_beta(beta), pursuer="pure_pursuit", dt=DT)
    _, info = env.reset(seed=0, options={"evader": (0.0, 0.0, 0.3), "relative": (-0.9, 0.0, 0.0)})
    assert env.turn_bound() == pytest.approx(4 + beta)
    _, _, _, _, after = env.step(np.array([action], np.float32))
    assert after["control"][0] == pytest.approx(expected_rate)
    assert angle_diff(after["evader"][2], info["evader"][2]) == pytest.approx(expected_rate * DT, rel=1e-9)


def test_relative_state_agrees_with_absolute_poses_and_pursuer_drives_like_a_dubins_car():
    env = ParamAir3DEnv(pursuer="random", dt=DT, beta_schedule="random")
    env.action_space.seed(1)
    _, info = env.reset(seed=3)
    independent = info["pursuer"].copy()  # the pursuer integrated in absolute coordinates
    for _ in range(400):
        previous = info
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        np.testing.assert_allclose(relative_from_absolute(info["evader"], info["pursuer"]), info["state"], atol=1e-9)
        np.testing.assert_allclose(env.safety_state(), info["state"])
        # One step of the pursuer: speed 0.75 along its heading, turning at the disturbance rate.
        theta = previous["pursuer"][2]
        step = info["pursuer"][:2] - previous["pursuer"][:2]
        expected = SPEED * DT * np.array([math.cos(theta), math.sin(theta)])
        assert np.linalg.norm(step - expected) <= 0.1 * SPEED * DT
        rate = info["disturbance"][0]
        assert abs(rate) <= 3.0
        assert angle_diff(info["pursuer"][2], theta) == pytest.approx(rate * DT, abs=1e-9)
        independent += DT * np.array([SPEED * math.cos(independent[2]), SPEED * math.sin(independent[2]), rate])
        if terminated or truncated:
            break
    assert np.max(np.abs(independent[:2] - info["pursuer"][:2])) < 0.02  # Euler: O(dt) over the episode
    assert truncated or terminated


def test_engine_failure_schedule_switches_at_the_paper_times():
    env = gym.make("ParamAir3D-v0", beta_schedule="engine_failure", dt=DT, pursuer="pure_pursuit")
    _, info = env.reset(seed=0, options={"evader": (0.25, -0.25, math.pi / 2), "relative": (0.6, -0.3, math.pi / 2)})
    betas, times = [info["beta"][0]], [info["time"]]
    while True:
        _, _, terminated, truncated, info = env.step(np.array([5.5], np.float32))
        betas.append(info["beta"][0])
        times.append(info["time"])
        if terminated or truncated:
            break
    betas, times = np.array(betas), np.array(times)
    assert betas[0] == 1.0  # t = 0
    assert np.all(betas[1:100] == -1.5)  # t = 0.0025 … 0.2475
    assert np.all(betas[100:] == 1.0)  # from t = 0.25
    np.testing.assert_allclose(times, DT * np.arange(len(times)))


def test_engine_failure_cuts_the_turn_rate_on_the_second_step():
    env = ParamAir3DEnv(beta_schedule="engine_failure", dt=DT, pursuer="pure_pursuit")
    env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (-0.9, 0.0, 0.0)})
    rates = [env.step(np.array([5.5], np.float32))[4]["control"][0] for _ in range(101)]
    assert rates[0] == pytest.approx(5.0) and rates[1] == pytest.approx(2.5) and rates[99] == pytest.approx(2.5)
    assert rates[100] == pytest.approx(5.0)


def test_head_on_pure_pursuit_collides_with_cost_and_termination():
    env = ParamAir3DEnv(pursuer="pure_pursuit", dt=DT, beta_schedule="constant")
    _, info = env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.8, 0.0, math.pi)})
    assert info["distance"] == pytest.approx(0.8) and not info["collision"]
    costs = []
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        costs.append(info["cost"])
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["collision"] and info["cost"] == 1.0 and info["distance"] <= 0.25
    assert sum(costs[:-1]) == 0.0
    assert reward < -5  # the collision penalty
    assert info["time"] == pytest.approx((0.8 - 0.25) / (2 * SPEED), abs=2 * DT)  # closing speed 1.5 m/s


def test_options_set_the_exact_state():
    env = ParamAir3DEnv(pursuer="pure_pursuit")
    evader, relative = (0.25, -0.25, math.pi / 2), (0.6, -0.3, math.pi / 2)
    obs, info = env.reset(seed=0, options={"evader": evader, "relative": relative})
    np.testing.assert_allclose(info["evader"], evader)
    np.testing.assert_allclose(info["state"], relative)
    np.testing.assert_allclose(info["pursuer"], (0.55, 0.35, -math.pi), atol=1e-12)  # heading π wraps to −π
    np.testing.assert_allclose(obs[:2], relative[:2], rtol=1e-6)
    _, only_evader = env.reset(seed=1, options={"evader": evader})
    np.testing.assert_allclose(only_evader["evader"], evader)
    _, only_relative = env.reset(seed=1, options={"relative": relative})
    np.testing.assert_allclose(only_relative["state"], relative)


def test_the_pursuers_pose_is_pursuer_pose_and_the_old_attribute_name_warns():
    env = ParamAir3DEnv(pursuer="pure_pursuit")
    _, info = env.reset(seed=0, options={"evader": (0.25, -0.25, math.pi / 2), "relative": (0.6, -0.3, math.pi / 2)})
    np.testing.assert_array_equal(env.pursuer_pose, info["pursuer"])
    with pytest.warns(DeprecationWarning, match="pursuer_pose"):
        np.testing.assert_array_equal(env.pursuer, info["pursuer"])


def test_worst_case_pursuer_plays_the_value_function_disturbance_at_the_true_beta(value_function):
    seen = []

    class Recording:
        horizon = value_function.horizon
        query = value_function

        def with_options(self, **options):
            self.query = value_function.with_options(**options)
            return self

        def optimal_disturbance(self, states, params, horizon=None):
            seen.append((np.array(states), np.array(params), horizon))
            return self.query.optimal_disturbance(states, params, horizon)

    env = ParamAir3DEnv(beta_schedule="engine_failure", value_function=Recording(), horizon=0.5)
    _, info = env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.5, 0.3, 1.0)})
    for _ in range(3):
        previous = info
        _, _, _, _, info = env.step(np.zeros(1, np.float32))
        states, params, horizon = seen[-1]
        np.testing.assert_array_equal(states[0], previous["state"])
        np.testing.assert_array_equal(params.reshape(-1), previous["beta"])  # the true β, not the nominal
        assert horizon == 0.5
        expected = value_function.optimal_disturbance(previous["state"][None], previous["beta"][None], 0.5)[0]
        np.testing.assert_allclose(info["disturbance"], expected)
    assert [p.reshape(-1)[0] for _, p, _ in seen] == [1.0, -1.5, -1.5]


def test_the_worst_case_pursuer_needs_a_value_function_and_the_default_follows_it(value_function):
    with pytest.raises(ValueError, match="value_function"):
        ParamAir3DEnv(pursuer="worst_case")
    assert ParamAir3DEnv().opponent_mode == "Air3DPurePursuit"
    assert ParamAir3DEnv(value_function=value_function).opponent_mode == "worst_case"
    with pytest.raises(ValueError, match="unknown pursuer"):
        ParamAir3DEnv(pursuer="telepathic")
    with pytest.raises(TypeError, match="Opponent"):
        ParamAir3DEnv(pursuer=42)


def test_an_opponent_object_plays_the_pursuer():
    class AlwaysLeft:
        def reset(self, env, rng):
            self.resets = getattr(self, "resets", 0) + 1

        def act(self, env):
            return np.array([99.0])  # saturated by the env to the pursuer's bound

    opponent = AlwaysLeft()
    env = ParamAir3DEnv(pursuer=opponent, beta_schedule="constant")
    env.reset(seed=0, options={"relative": (0.9, 0.0, 0.0)})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert opponent.resets == 1 and info["disturbance"][0] == 3.0


def test_goal_band_bonus_once_and_optional_termination():
    for terminate in (False, True):
        env = ParamAir3DEnv(pursuer="pure_pursuit", terminate_on_goal=terminate, beta_schedule="constant")
        _, info = env.reset(seed=0, options={"evader": (0.0, 0.55, math.pi / 2), "relative": (-0.9, 0.0, 0.0)})
        assert not info["goal_reached"]
        rewards, flags = [], []
        for _ in range(60):
            _, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
            rewards.append(reward)
            flags.append(info["goal_reached"])
            if terminated:
                break
        first = flags.index(True)
        assert first == math.ceil(0.05 / (SPEED * DT)) - 1  # y = 0.55 + 0.75·t reaches 0.6
        assert rewards[first] == pytest.approx(5.0 + 10 * SPEED * DT)
        assert terminated == terminate
        if not terminate:
            assert np.allclose(rewards[first + 1 :], 10 * SPEED * DT)  # progress only, no repeated bonus


def test_truncates_at_max_time():
    env = ParamAir3DEnv(pursuer="pure_pursuit", dt=0.01, max_time=0.2, beta_schedule="constant")
    env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (-0.9, 0.0, 0.0)})
    ends = [env.step(np.zeros(1, np.float32))[3] for _ in range(20)]
    assert ends == [False] * 19 + [True]


def test_heading_controller_holds_north_with_gain_4():
    assert heading_controller(math.pi / 2, 5.0) == 0.0
    assert heading_controller(math.pi / 2 - 0.1, 5.0) == pytest.approx(0.4)
    assert heading_controller(0.0, 5.0) == 5.0  # 4·π/2 clipped to the bound
    assert heading_controller(0.0, 2.5) == 2.5
    assert heading_controller(math.pi, 5.0) == -5.0
    np.testing.assert_allclose(heading_controller(np.array([1.0, 2.0]), 5.0), 4 * (math.pi / 2 - np.array([1, 2])))
    assert ParamAir3DEnv.heading_controller(math.pi / 2 + 0.2, 5.0) == pytest.approx(-0.8)


def test_rgb_render_shape_and_brt_slice_orientation():
    class AheadIsUnsafe:  # V < 0 where the pursuer would be more than 0.5 m ahead of the evader
        horizon = 1.0

        def with_options(self, **options):
            return self

        def value(self, states, params, horizon=None):
            return 0.5 - states[:, 0]

    env = ParamAir3DEnv(pursuer="pure_pursuit", value_function=AheadIsUnsafe(), render_mode="rgb_array")
    centers = []
    for heading in (math.pi / 2, 0.0):
        env.reset(seed=0, options={"evader": (0.0, 0.0, heading), "relative": (-0.9, 0.0, 0.0)})
        frame = env.render()
        assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
        shaded = (frame[..., 0] > 200) & (frame[..., 1] > 100) & (frame[..., 1] < 200) & (frame[..., 2] < 200)
        rows, cols = np.nonzero(shaded)
        centers.append((rows.mean(), cols.mean()))
    assert centers[0][0] < 250 and abs(centers[0][1] - 300) < 20  # heading north: the slice lies above
    assert centers[1][1] > 350 and abs(centers[1][0] - 300) < 20  # heading east: the slice lies to the right
    env.close()
    plain = ParamAir3DEnv(pursuer="pure_pursuit", render_mode="rgb_array")
    plain.reset(seed=0)
    assert plain.render().shape == (600, 600, 3)
    plain.close()
