"""ParamThreeVehicle-v0: API conformance, kinematics, β-dependent collisions, pursuers, goals, walls."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401  (registers the environments)
from safe_envs import get_system
from safe_envs.envs.three_vehicle import ParamThreeVehicleEnv, reflect_at_walls
from safe_envs.schedules import ConstantSchedule

torch.set_num_threads(1)

SYSTEM = get_system("three_vehicle")
DT = 0.02
# Evaders in their lanes, pursuer in the middle heading east: nobody is near anybody for ~1 s.
CLEAR_STATE = np.array([-0.8, 0.6, 0.1, 0.8, -0.6, math.pi, 0.0, 0.0, 0.0])
ZERO = np.zeros(2, dtype=np.float32)


def wrap(angle: float) -> float:
    """The angle in [−π, π), the state's convention."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def fixed_beta(beta) -> ConstantSchedule:
    return ConstantSchedule(SYSTEM.beta_low, SYSTEM.beta_high, np.asarray(beta, dtype=np.float64))


class StubValueFunction:
    """Records the queries of the worst-case pursuer and answers a fixed disturbance."""

    def __init__(self, disturbance: float):
        self.disturbance = disturbance
        self.params = []

    def with_options(self, **options):
        return self

    def optimal_disturbance(self, states, params, horizon=None):
        assert np.asarray(states).shape == (1, 9)
        self.params.append(np.array(params).reshape(-1))
        return np.full((1, 1), self.disturbance)


def test_passes_gymnasium_and_sb3_checkers():
    env = gym.make("ParamThreeVehicle-v0")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*normalized.*")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)


def test_seeded_reset_reproducible_and_seeds_differ():
    env = ParamThreeVehicleEnv(pursuer="random")
    action = np.array([0.3, -0.2], dtype=np.float32)
    first = [env.reset(seed=3)[0]] + [env.step(action)[0] for _ in range(20)]
    again = [env.reset(seed=3)[0]] + [env.step(action)[0] for _ in range(20)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert not np.allclose(first[0], env.reset(seed=4)[0])


def test_default_starts_are_collision_free_and_inside_the_arena():
    env = ParamThreeVehicleEnv()
    for seed in range(20):
        _, info = env.reset(seed=seed)
        assert not info["collision"] and info["cost"] == 0.0
        assert np.all(np.abs(info["state"][[0, 1, 3, 4, 6, 7]]) <= 1.0)
        assert np.all((info["beta"] >= -1) & (info["beta"] <= 1))


def test_zero_action_drives_evaders_straight_at_speed():
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule="constant")
    env.reset(seed=0, options={"state": CLEAR_STATE})
    states = [env.state.copy()]
    for _ in range(40):
        _, _, terminated, truncated, info = env.step(ZERO)
        assert not (terminated or truncated or info["wall_bounce"])
        states.append(env.state.copy())
    states = np.array(states)
    for car in range(3):
        heading = CLEAR_STATE[3 * car + 2]
        steps = np.diff(states[:, 3 * car : 3 * car + 2], axis=0)
        np.testing.assert_allclose(
            steps / DT, np.tile([0.6 * math.cos(heading), 0.6 * math.sin(heading)], (40, 1)), atol=1e-9
        )
        np.testing.assert_allclose(states[:, 3 * car + 2], wrap(heading))


def test_turn_rates_saturate_at_the_bound():
    env = ParamThreeVehicleEnv(pursuer="straight")
    env.reset(seed=0, options={"state": CLEAR_STATE})
    _, _, _, _, info = env.step(np.array([5.0, -5.0]))
    headings = info["state"][[2, 5]]
    expected = [CLEAR_STATE[2] + 1.1 * DT, wrap(CLEAR_STATE[5] - 1.1 * DT)]
    np.testing.assert_allclose(headings, expected)
    env.reset(seed=0, options={"state": CLEAR_STATE})
    _, _, _, _, info = env.step(np.array([0.5, -0.3], dtype=np.float32))
    np.testing.assert_allclose(info["state"][2], CLEAR_STATE[2] + 0.5 * DT, rtol=1e-6)


@pytest.mark.parametrize("beta_e1p", [-0.6, 0.0, 0.8])
def test_collision_fires_exactly_when_the_distance_crosses_the_beta_radius(beta_e1p):
    """e1 and the pursuer drive head-on (closing at 1.2 m/s); the first colliding step follows R(β)."""
    beta = np.array([0.3, beta_e1p, -0.5])
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule=fixed_beta(beta))
    state = np.array([-0.5, 0.0, 0.0, -0.5, 0.9, math.pi, 0.31, 0.0, math.pi])
    _, info = env.reset(seed=0, options={"state": state})
    radii = 0.1875 * beta + 0.3125
    np.testing.assert_allclose(info["radii"], radii)
    expected_step = math.ceil((0.81 - radii[1]) / (1.2 * DT))
    distances = [info["distances"][1]]
    for _ in range(100):
        _, reward, terminated, _, info = env.step(ZERO)
        distances.append(info["distances"][1])
        if terminated:
            break
    assert len(distances) - 1 == expected_step
    assert info["collision"] and info["cost"] == 1.0 and info["collision_pair"] == "e1p"
    assert distances[-1] <= radii[1] < distances[-2]
    assert reward < 0


def test_evader_pair_collision_uses_its_own_radius():
    beta = np.array([1.0, -1.0, -1.0])  # R_e1e2 = 0.5, pursuer radii 0.125
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule=fixed_beta(beta))
    state = np.array([-0.4, 0.0, 0.0, 0.4, 0.0, math.pi, 0.0, -0.9, 0.0])
    env.reset(seed=0, options={"state": state})
    steps = 0
    for steps in range(1, 100):  # noqa: B007  (the count is the result)
        _, _, terminated, _, info = env.step(ZERO)
        if terminated:
            break
    assert info["collision_pair"] == "e1e2"
    assert steps == math.ceil((0.8 - 0.5) / (1.2 * DT))


def test_pure_pursuit_turns_towards_the_nearer_evader():
    env = ParamThreeVehicleEnv(pursuer="pure_pursuit")
    # pursuer at the origin heading east; e2 is nearer, north of it: the pursuer turns left (max rate)
    state = np.array([-0.9, -0.9, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
    env.reset(seed=0, options={"state": state})
    _, _, _, _, info = env.step(ZERO)
    assert info["pursuer_turn_rate"] == pytest.approx(1.1)
    state[4] = -0.6  # now south of it: turns right
    env.reset(seed=0, options={"state": state})
    _, _, _, _, info = env.step(ZERO)
    assert info["pursuer_turn_rate"] == pytest.approx(-1.1)


def test_worst_case_pursuer_plays_the_value_functions_disturbance_at_the_true_beta():
    stub = StubValueFunction(0.7)
    env = ParamThreeVehicleEnv(pursuer="worst_case", value_function=stub, beta_schedule="random_drift")
    env.reset(seed=0, options={"state": CLEAR_STATE})
    for _ in range(5):
        beta_before = env.beta.copy()
        _, _, _, _, info = env.step(ZERO)
        np.testing.assert_allclose(stub.params[-1], beta_before)
        assert info["pursuer_turn_rate"] == pytest.approx(0.7)
    np.testing.assert_allclose(info["state"][8], 5 * 0.7 * DT)
    saturating = ParamThreeVehicleEnv(pursuer="worst_case", value_function=StubValueFunction(5.0))
    saturating.reset(seed=0, options={"state": CLEAR_STATE})
    assert saturating.step(ZERO)[4]["pursuer_turn_rate"] == pytest.approx(1.1)


def test_the_default_pursuer_without_value_function_is_pure_pursuit_and_worst_case_needs_one():
    with pytest.raises(ValueError, match="value_function"):
        ParamThreeVehicleEnv(pursuer="worst_case")
    runs = []
    for pursuer in (None, "pure_pursuit"):
        env = ParamThreeVehicleEnv(pursuer=pursuer)
        env.reset(seed=5)
        runs.append([env.step(ZERO)[0] for _ in range(30)])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_goals_latch_and_both_end_the_episode():
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule="constant")
    state = np.array([0.6, 0.6, 0.0, -0.5, -0.6, math.pi, 0.0, 0.0, math.pi / 2])
    env.reset(seed=0, options={"state": state, "goals": ((0.8, 0.6), (-0.8, -0.6))})
    rewards, flags = [], []
    for _ in range(100):
        _, reward, terminated, _, info = env.step(ZERO)
        rewards.append(reward)
        flags.append(info["evader_goals_reached"].copy())
        if terminated:
            break
    flags = np.array(flags)
    first_e1 = int(np.argmax(flags[:, 0]))
    assert first_e1 == math.ceil((0.2 - 0.15) / (0.6 * DT)) - 1
    assert np.all(flags[first_e1:, 0]), "evader 1's arrival stays latched after it drives past its goal"
    assert rewards[first_e1] > env.arrival_bonus
    assert terminated and info["goal_reached"] and not info["collision"]
    assert len(rewards) == math.ceil((0.3 - 0.15) / (0.6 * DT))


def test_cars_bounce_off_the_walls():
    state = np.array([1.01, 0.0, 0.2, 0.0, -1.02, -math.pi / 2, 0.0, 0.0, 0.0])
    reflected, bounced = reflect_at_walls(state)
    np.testing.assert_allclose(reflected[:3], [0.99, 0.0, math.pi - 0.2])
    np.testing.assert_allclose(reflected[3:6], [0.0, -0.98, math.pi / 2])
    np.testing.assert_array_equal(bounced, [True, True, False])
    env = ParamThreeVehicleEnv(pursuer="straight", walls=True)
    env.reset(seed=0, options={"state": np.array([0.995, 0.5, 0.0, 0.0, -0.6, 0.0, -0.5, 0.0, math.pi])})
    _, _, _, _, info = env.step(ZERO)
    assert info["wall_bounce"]
    np.testing.assert_allclose(info["state"][:3], [2 - (0.995 + 0.6 * DT), 0.5, -math.pi])


def test_the_default_plane_is_open_and_the_safety_state_follows_the_cars():
    """No wall: a car drives on past x = 1. The filter sees the poses relative to the closest
    pair, the same for the whole formation shifted anywhere, and never a pair farther apart than it is."""
    start = np.array([0.995, 0.5, 0.0, 0.0, -0.6, 0.0, -0.5, 0.0, math.pi])
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule="constant")
    env.reset(seed=0, options={"state": start})
    for _ in range(20):
        _, _, _, _, info = env.step(ZERO)
        assert not info["wall_bounce"]
    assert env.state[0] == pytest.approx(0.995 + 20 * 0.6 * DT)
    assert env.observation_space.contains(env._get_obs())
    shifted = ParamThreeVehicleEnv(pursuer="straight")
    shifted.reset(seed=0, options={"state": start})
    shifted.state = env.state + np.tile([3.0, -7.0, 0.0], 3)  # the same formation elsewhere on the plane
    np.testing.assert_allclose(shifted.safety_state(), env.safety_state(), atol=1e-12)
    system = env.system
    seen, true = system.pairwise_distances(env.safety_state()), system.pairwise_distances(env.state)
    assert seen.min() == pytest.approx(true.min()) and np.all(seen <= true + 1e-12)
    # a spread formation: the closest pair (e2, p) is centred and seen as it is, the far car is
    # projected onto the box: never farther from the others than it is, and never onto one of them
    env.state = np.array([2.5, 0.0, 0.0, -0.4, 0.3, 1.0, -0.6, -0.5, 2.0])
    relative = env.safety_state()
    assert np.all(np.abs(relative[[0, 1, 3, 4, 6, 7]]) <= 1.0)
    np.testing.assert_allclose(relative[[3, 4]] + relative[[6, 7]], 0.0, atol=1e-12)
    true, seen = system.pairwise_distances(env.state), system.pairwise_distances(relative)
    assert seen[2] == pytest.approx(true[2]) and np.all(seen <= true + 1e-12) and np.all(seen[:2] > 0.5)
    np.testing.assert_allclose(relative[[2, 5, 8]], env.state[[2, 5, 8]])


def test_truncates_at_max_time():
    env = ParamThreeVehicleEnv(pursuer="straight", max_time=0.2, beta_schedule=fixed_beta([-1, -1, -1]))
    env.reset(seed=0, options={"state": CLEAR_STATE})
    outcomes = [env.step(ZERO)[2:4] for _ in range(10)]
    assert outcomes[-1] == (False, True) and all(o == (False, False) for o in outcomes[:-1])


def test_radii_jump_grows_every_radius_to_half_a_metre_at_half_a_second():
    env = ParamThreeVehicleEnv(pursuer="straight", beta_schedule="radii_jump", max_time=2.0)
    env.reset(seed=0, options={"state": CLEAR_STATE})
    radii = {}
    for _ in range(60):
        _, _, terminated, _, info = env.step(ZERO)
        radii[round(info["time"], 6)] = info["radii"]
        assert not terminated
    np.testing.assert_allclose(radii[0.48], [0.3125] * 3)  # nominal β = 0
    np.testing.assert_allclose(radii[0.5], [0.5] * 3)  # β = 1 from 0.5 s on
    np.testing.assert_allclose(radii[1.2], [0.5] * 3)


def test_rgb_render_shape():
    env = ParamThreeVehicleEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3
    env.close()


def test_straight_line_clearance_is_the_closest_approach_within_the_horizon_minus_the_radius():
    from safe_envs.envs.three_vehicle_arguments import straight_line_clearance

    radii = np.array([0.1, 0.2, 0.3])
    # evader 1 and the pursuer head for each other along y = 0, 2 m apart; evader 2 far off, parked heading north
    state = np.array([-1.0, 0.0, 0.0, 0.0, 5.0, np.pi / 2, 1.0, 0.0, np.pi])
    # closing at 1.2 m/s: they meet (distance 0) after 1.67 s, within 2 s: clearance −0.2 (e1p's radius)
    assert straight_line_clearance(state, radii, 0.6, 2.0) == pytest.approx(-0.2)
    # within 1 s they close to 2 − 1.2 = 0.8 m: clearance 0.8 − 0.2; the e2 pairs are farther
    assert straight_line_clearance(state, radii, 0.6, 1.0) == pytest.approx(0.6)
    # offset by 0.5 m sideways they pass at 0.5 m: clearance 0.5 − 0.2
    state[7] = 0.5
    assert straight_line_clearance(state, radii, 0.6, 2.0) == pytest.approx(0.3)
