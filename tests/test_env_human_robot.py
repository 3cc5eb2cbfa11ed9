"""ParamHumanRobot-v0: API conformance, the human model, belief dynamics, events, safety interface."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401  (registers the environments)
from filters import SafetyFilter
from filters.model.network import ValueNetwork
from filters.model.value_function import ValueFunction
from safe_envs import get_system
from safe_envs.envs.human_robot import ParamHumanRobotEnv, goal_seeking_action
from safe_envs.systems.human_robot import HUMAN_GOAL, HUMAN_SPEED

torch.set_num_threads(1)

# A robot that circles in the bottom-right corner, well away from the human.
OUT_OF_THE_WAY = {"robot": (1.5, -1.5, 0.0)}
CIRCLE = np.array([2.0], dtype=np.float32)


def boundary_value_function() -> ValueFunction:
    """A value function equal to its boundary condition, V = ‖p − p_H‖ − 0.1, at every τ."""
    network = ValueNetwork(get_system("human_robot"), hidden_width=16, hidden_layers=2)
    with torch.no_grad():
        network.output.weight.zero_()
        network.output.bias.zero_()
    return ValueFunction(network, {})


def rollout(env, steps, action=CIRCLE, seed=0, options=OUT_OF_THE_WAY):
    """Infos of reset and of each step until the episode ends or ``steps`` steps."""
    _, info = env.reset(seed=seed, options=options)
    infos = [info]
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_passes_gymnasium_and_sb3_checkers():
    env = gym.make("ParamHumanRobot-v0")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*normalized.*")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)


def test_seeded_reset_reproducible_and_seeds_differ():
    env = ParamHumanRobotEnv()
    first = [env.reset(seed=7)[0]] + [env.step(CIRCLE)[0] for _ in range(20)]
    again = [env.reset(seed=7)[0]] + [env.step(CIRCLE)[0] for _ in range(20)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    other = env.reset(seed=8)[0]
    assert not np.allclose(first[0], other)


def test_info_contents_and_beta_is_human_position_and_belief():
    env = ParamHumanRobotEnv()
    _, info = env.reset(seed=0, options={"robot": (0.0, -1.6, math.pi / 2), "human": (-1.6, 0.0), "belief": 0.7})
    for key in ("beta", "cost", "collision", "goal_reached", "state", "time", "belief", "human", "robot", "distance"):
        assert key in info
    np.testing.assert_allclose(info["beta"], [-1.6, 0.0, 0.7])
    np.testing.assert_allclose(info["state"], [0.0, -1.6])
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    np.testing.assert_allclose(info["beta"], [*info["human"][:2], info["belief"]])
    np.testing.assert_allclose(env.unwrapped.beta, info["beta"])
    np.testing.assert_allclose(info["time"], env.dt)


def test_human_walks_at_human_speed_every_step():
    env = ParamHumanRobotEnv()
    infos = rollout(env, 100)
    assert len(infos) == 101, "the circling robot should neither collide nor leave"
    positions = np.array([info["human"][:2] for info in infos])
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) / env.dt
    assert np.linalg.norm(positions[-1] - HUMAN_GOAL) > 0.1, "the human should still be walking"
    np.testing.assert_allclose(speeds, HUMAN_SPEED, rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_belief_stays_high_while_the_human_walks_straight(seed):
    env = ParamHumanRobotEnv(obstacle_radius=0.0)
    infos = rollout(env, 100, seed=seed)
    beliefs = np.array([info["belief"] for info in infos])
    assert beliefs[5:].min() > 0.9
    lateral = np.array([info["human"][1] for info in infos])
    assert np.abs(lateral).max() < 0.2, "without obstacle the human walks along its straight line"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_belief_drops_during_the_detour_round_the_obstacle(seed):
    env = ParamHumanRobotEnv()
    infos = rollout(env, 100, seed=seed)
    beliefs = np.array([info["belief"] for info in infos])
    human = np.array([info["human"][:2] for info in infos])
    near = np.linalg.norm(human - env.obstacle_center, axis=1) < env.obstacle_radius + 0.6
    first_near = int(np.argmax(near))
    assert beliefs[5:first_near].min() > 0.9, "confident while the way is clear"
    assert beliefs[near].min() < 0.5, "the detour cannot be explained by the confident model"
    assert np.abs(human[near, 1]).max() > env.obstacle_radius, "the human walks round the obstacle"
    assert np.linalg.norm(human - env.obstacle_center, axis=1).min() > env.obstacle_radius
    # and the belief recovers once the human heads for its goal again
    assert beliefs[-1] > 0.9


def test_distracted_schedule_is_the_humans_true_concentration():
    env = ParamHumanRobotEnv(obstacle_radius=0.0, beta_schedule="distracted")
    infos = rollout(env, 100)
    times = np.array([info["time"] for info in infos])
    beliefs = np.array([info["belief"] for info in infos])
    kappa = np.array([info["concentration"] for info in infos])
    drawn_at = times - env.dt  # each step's heading is drawn at the time the step starts
    clear = (np.abs(drawn_at - 1.0) > env.dt / 2) & (np.abs(drawn_at - 2.5) > env.dt / 2)  # off the switch times
    erratic = (drawn_at > 1.0) & (drawn_at < 2.5)
    assert np.all(kappa[1:][(erratic & clear)[1:]] == 0.1)
    assert np.all(kappa[1:][(~erratic & clear)[1:]] == env.human_concentration)
    assert beliefs[(times > 0.3) & (times < 1.0)].min() > 0.9
    assert beliefs[erratic].min() < 0.5
    assert beliefs[-1] > 0.9


def test_robot_driven_into_the_human_collides():
    env = ParamHumanRobotEnv()
    env.reset(seed=0, options={"robot": (-0.6, 0.0, math.pi), "human": (-1.6, 0.0)})
    costs, distances = [], []
    for _ in range(100):
        to_human = env.human - env.robot[:2]
        error = math.remainder(math.atan2(to_human[1], to_human[0]) - env.robot[2], 2 * math.pi)
        _, reward, terminated, truncated, info = env.step(np.array([np.clip(4 * error, -2, 2)], dtype=np.float32))
        costs.append(info["cost"])
        distances.append(info["distance"])
        if terminated or truncated:
            break
    assert terminated and info["collision"] and info["cost"] == 1.0
    assert distances[-1] <= 0.3 < distances[-2], "it fires on the first step within the collision radius"
    assert reward < 0
    assert costs[:-1] == [0.0] * (len(costs) - 1)


def test_goal_seeking_robot_reaches_its_goal_when_the_human_is_elsewhere():
    env = ParamHumanRobotEnv()
    obs, _ = env.reset(seed=0, options={"robot": (0.0, -1.6, 1.0), "human": (1.75, 0.0)})
    np.testing.assert_allclose(goal_seeking_action(obs), goal_seeking_action(env), atol=1e-5)
    total = 0.0
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(goal_seeking_action(obs))
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["goal_reached"] and not info["collision"]
    assert total > env.goal_bonus
    assert np.linalg.norm(info["robot"][:2] - env.robot_goal) <= env.goal_radius


def test_leaving_the_workspace_terminates():
    env = ParamHumanRobotEnv()
    env.reset(seed=0, options={"robot": (1.9, -1.5, 0.0)})
    for _ in range(10):
        _, _, terminated, _, info = env.step(np.zeros(1, dtype=np.float32))
        if terminated:
            break
    assert terminated and info["out_of_bounds"] and not info["collision"]


def test_turn_rate_saturates_at_two():
    env = ParamHumanRobotEnv()
    env.reset(seed=0, options=OUT_OF_THE_WAY)
    env.step(np.array([5.0], dtype=np.float32))
    np.testing.assert_allclose(env.robot[2], 2.0 * env.dt)


@pytest.mark.filterwarnings("ignore:the safety filter runs on:UserWarning")
def test_the_filter_reads_v_minus_the_radius_and_turns_up_the_gradient():
    env = ParamHumanRobotEnv(lookahead=1.0)
    # the gradient method at a threshold above every margin here: the filter always overrides
    guard = SafetyFilter(boundary_value_function(), method="gradient", threshold=10.0)
    guard.check_env(env)
    turn_left = np.array([[1.0]], dtype=np.float32)

    def decide(options):
        env.reset(seed=0, options=options)
        return guard.filter([env], turn_left)

    applied, details = decide({"robot": (0.0, 0.0, math.pi / 2), "human": (0.5, 0.0), "belief": 0.3})
    # V of the FRT at the look-ahead, minus the collision radius: ‖p − p_H‖ − 0.1 − 0.3
    np.testing.assert_allclose(details["value"], [0.5 - 0.1 - 0.3], atol=1e-5)
    np.testing.assert_allclose(env.nominal_filter_beta(), [0.5, 0.0, 1.0])
    np.testing.assert_allclose(env.nominal_beta, [0.0, 0.0, 1.0])
    # human to the east: V grows westwards, so a north-facing robot turns left at full rate
    np.testing.assert_allclose(applied, [[2.0]])
    applied, _ = decide({"robot": (0.0, 0.0, math.pi / 2), "human": (-0.5, 0.0)})
    np.testing.assert_allclose(applied, [[-2.0]])
    # human straight behind: ∇V points the way the robot faces, no turn
    applied, details = decide({"robot": (0.0, 0.0, math.pi / 2), "human": (0.0, -0.5)})
    assert details["filter_active"].all()
    np.testing.assert_allclose(applied, [[0.0]], atol=1e-4)


def test_rgb_render_shape_and_frt_overlay():
    plain = ParamHumanRobotEnv(render_mode="rgb_array")
    plain.reset(seed=0)
    frame = plain.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    with_vf = ParamHumanRobotEnv(render_mode="rgb_array", value_function=boundary_value_function(), lookahead=1.0)
    with_vf.reset(seed=0)
    overlay = with_vf.render()
    assert overlay.shape == frame.shape
    assert np.any(overlay != frame)
    plain.close()
    with_vf.close()


def test_arc_pursuit_walker_heads_for_the_robot_within_the_predicted_arc():
    """walker="arc_pursuit": every heading lies within ±w(b) of the goal direction at the belief the
    env held before the step; it is the bearing to the robot where that is inside the arc, else the
    arc's nearer edge (a robot ahead of the walker, and one beside it)."""
    from safe_envs.systems.human_robot import arc_half_width
    from safe_envs.systems.sets import wrap_angle

    env = ParamHumanRobotEnv(walker="arc_pursuit")
    system = env.system
    seen = {"inside": 0, "clipped": 0}
    for robot in ([0.0, 0.3, 0.0], [-1.0, 1.5, math.pi / 2]):
        env.reset(seed=0, options={"robot": np.array(robot), "human": np.array([-1.0, 0.0]), "belief": 0.9})
        for _ in range(20):
            human, belief, position = env.human.copy(), env.belief, env.robot[:2].copy()
            _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
            heading = math.atan2(*(env.human - human)[::-1])
            goal = float(system.goal_heading(human))
            width = float(arc_half_width(np.array(belief)))
            offset = wrap_angle(math.atan2(*(position - human)[::-1]) - goal)
            if abs(offset) < width:
                seen["inside"] += 1
                assert abs(wrap_angle(heading - goal - offset)) < 1e-9
            else:
                seen["clipped"] += 1
                assert abs(wrap_angle(heading - goal - math.copysign(width, offset))) < 1e-9
            if terminated:
                break
    assert seen["inside"] and seen["clipped"]
    with pytest.raises(ValueError, match="walker must be one of"):
        ParamHumanRobotEnv(walker="greedy")
    check_env(ParamHumanRobotEnv(walker="arc_pursuit"), skip_render_check=True)


def test_the_walkers_old_keyword_pursuer_still_works_with_a_deprecation_warning():
    """``pursuer=`` is the deprecated name of ``walker=``: same walk, same checks, a warning."""
    with pytest.warns(DeprecationWarning, match="walker="):
        old = ParamHumanRobotEnv(pursuer="arc_pursuit")
    new = ParamHumanRobotEnv(walker="arc_pursuit")
    assert old.walker == "arc_pursuit"
    with pytest.warns(DeprecationWarning, match="read walker"):
        assert old.pursuer == "arc_pursuit"
    for env in (old, new):
        env.reset(seed=3, options={"robot": np.array([0.0, 0.3, 0.0]), "human": np.array([-1.0, 0.0])})
        for _ in range(10):
            env.step(np.array([0.5], dtype=np.float32))
    np.testing.assert_array_equal(old.human, new.human)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="pursuer must be one of"):
        ParamHumanRobotEnv(pursuer="greedy")
    with pytest.warns(DeprecationWarning), pytest.raises(TypeError, match="walker=... only"):
        ParamHumanRobotEnv(walker="arc_pursuit", pursuer="arc_pursuit")
