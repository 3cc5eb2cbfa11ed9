"""The trajectory check: the robot's own predicted path against the human's time-indexed tube."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
import safe_envs.scenarios
from filters import SafetyFilterWrapper, load_value_function
from filters.guard.trajectory import disc_points
from safe_envs.motion import DubinsMotion


def goal_seeker(env) -> np.ndarray:
    """Turn towards the goal with gain 3, saturated at ±2 rad/s: knows nothing of the human."""
    core = env.unwrapped
    offset = core.robot_goal - core.robot[:2]
    error = (np.arctan2(offset[1], offset[0]) - core.robot[2] + np.pi) % (2 * np.pi) - np.pi
    return np.array([np.clip(3.0 * error, -2.0, 2.0)], dtype=np.float32)


def test_the_motion_model_predicts_the_path_the_env_takes():
    env = gym.make("ParamHumanRobot-v0")
    env.reset(seed=3)
    core = env.unwrapped
    motion = core.motion_model
    assert isinstance(motion, DubinsMotion) and motion.dt == core.dt
    turns = np.random.default_rng(0).uniform(-2, 2, 30).astype(np.float32)  # as the env receives them
    predicted = motion.predict(core.motion_state()[None], turns[None, None, :, None])[0, 0]
    for step, turn in enumerate(turns):
        env.step(np.array([turn], np.float32))
        np.testing.assert_allclose(core.robot[:2], predicted[step], rtol=0, atol=1e-12)


def test_the_disc_points_cover_the_collision_disc():
    points = disc_points(0.3)
    assert points.shape == (19, 2)
    radii = np.sort(np.linalg.norm(points, axis=1))
    np.testing.assert_allclose(radii, [0.0] + [0.15] * 6 + [0.3] * 12, atol=1e-12)
    # every point of the disc lies within 0.1 m (the human tube's initial radius) of a test point
    grid = np.stack(np.meshgrid(*2 * [np.linspace(-0.3, 0.3, 121)]), -1).reshape(-1, 2)
    grid = grid[np.linalg.norm(grid, axis=1) <= 0.3]
    nearest = np.min(np.linalg.norm(grid[:, None] - points[None], axis=2), axis=1)
    assert nearest.max() <= 0.1 + 1e-9


def test_the_trajectory_check_is_the_human_robot_default_and_needs_a_motion_model(hri):
    env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), hri)
    assert env.safety_filter.method == "trajectory"
    tolerance = env.safety_filter._trajectory.tolerance
    assert np.all(tolerance > 0) and np.all(np.diff(tolerance[:15]) >= 0)  # stored with the model, growing in τ
    air3d = load_value_function("air3d")
    with pytest.raises(ValueError, match="motion_model"):
        SafetyFilterWrapper(gym.make("ParamAir3D-v0"), air3d, method="trajectory")


def test_a_path_into_the_tube_is_refused_and_one_clear_of_it_passes(hri):
    env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0", beta_schedule="constant"), hri)
    # the human walks east along y = 0 towards its goal; the robot, 1.2 m ahead of it, drives at it
    env.reset(seed=0, options={"robot": (0.2, 0.0, np.pi), "human": (-1.0, 0.0), "belief": 0.99})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["filter_active"], "straight on meets the human within the second"
    # the same robot 1.3 m to the side, heading away from the human's path (and 0.7 m from the
    # workspace's edge, more than it drives in the second): straight on passes
    env.reset(seed=0, options={"robot": (0.2, 1.3, np.pi / 2), "human": (-1.0, 0.0), "belief": 0.99})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert not info["filter_active"]


def test_the_filter_keeps_the_robot_in_the_workspace_where_a_clear_path_inside_exists(hri):
    """A robot 0.5 m from the workspace's edge, heading out, the human far: the policy's straight
    path leaves the box and is overridden by a clear one inside, without a word of no safe option;
    far from the edge the same heading passes."""
    env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0", beta_schedule="constant"), hri)
    env.reset(seed=0, options={"robot": (1.0, 1.5, np.pi / 2), "human": (-1.6, -1.6), "belief": 0.99})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["filter_active"] and not info["no_safe_action"] and not info["out_of_bounds"]
    for _ in range(40):  # 2 s of a policy that drives straight on: the filter keeps it in the box
        _, _, terminated, _, info = env.step(np.zeros(1, np.float32))
        assert not info["out_of_bounds"] and not terminated
    env.reset(seed=0, options={"robot": (1.0, 0.0, np.pi / 2), "human": (-1.6, -1.6), "belief": 0.99})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert not info["filter_active"]


def test_a_goal_seeking_robot_under_the_filter_neither_collides_nor_fails_to_arrive(hri):
    """The default crossing, 4 episodes on seeds no tuning used: the robot that heads for its goal and
    knows nothing of the human is caught without the filter in most of them."""
    outcomes = {}
    for label in ("none", "adaptive"):
        collisions = arrivals = 0
        for seed in range(70_000, 70_004):
            env = gym.make("ParamHumanRobot-v0")
            if label == "adaptive":
                env = SafetyFilterWrapper(env, hri)
            env.reset(seed=seed)
            while True:
                _, _, terminated, truncated, info = env.step(goal_seeker(env))
                if terminated or truncated:
                    break
            collisions += info["collision"]
            arrivals += info["goal_reached"]
        outcomes[label] = (collisions, arrivals)
    assert outcomes["none"][0] >= 2, outcomes
    assert outcomes["adaptive"] == (0, 4), outcomes


def closest_approach(env, steps_cap: int = 400) -> tuple[bool, float]:
    """(collided, smallest clearance) of one episode of the goal-seeking robot."""
    closest = np.inf
    for _ in range(steps_cap):
        _, _, terminated, truncated, info = env.step(goal_seeker(env))
        closest = min(closest, float(info["clearance"]))
        if terminated or truncated:
            break
    return bool(info["collision"]), closest


def test_the_belief_decides_against_the_human_who_leaves_the_prediction(hri):
    """The paper's point: the "sidestep" human walks round its obstacle (the belief drops), then
    heads straight for the robot once within 1 m. The nominal filter, β frozen at full confidence,
    plans past the narrow predicted cone and is caught; the adaptive one, whose tube has widened,
    keeps clear. 2 episodes of 8 s on seeds no tuning used (the catch comes late, after a chase)."""
    caught = {}
    for mode in ("nominal", "adaptive"):
        outcomes = []
        for seed in (71_000, 71_001):
            env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0", walker="sidestep"), hri, mode=mode)
            env.reset(seed=seed)
            outcomes.append(closest_approach(env))
        caught[mode] = outcomes
    assert all(collided for collided, _ in caught["nominal"]), caught
    assert not any(collided for collided, _ in caught["adaptive"]), caught
    assert min(clear for _, clear in caught["adaptive"]) > 0.0, caught


def test_a_query_takes_one_time_to_go_per_state(hri):
    rng = np.random.default_rng(1)
    states = rng.uniform(-2, 2, (64, 2))
    params = np.column_stack([rng.uniform(-1.5, 1.5, (64, 2)), rng.uniform(0, 1, 64)])
    tau = rng.uniform(0, 1.5, 64)
    together = hri.value(states, params, horizon=tau)
    apart = [hri.value(states[i : i + 1], params[i], horizon=float(tau[i]))[0] for i in range(64)]
    np.testing.assert_allclose(together, apart, rtol=0, atol=1e-6)
    with pytest.raises(TypeError, match=r"array of shape \(64,\), one per state"):
        hri.value(states, params, horizon=tau[:10])
    with pytest.raises(ValueError, match="outside the trained range"):
        hri.value(states, params, horizon=np.full(64, 2.0))


def _check_and_cases(vf, count: int = 64, seed: int = 5):
    """The default filter's trajectory check, and robot poses near the human with random β."""
    env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), vf)
    check = env.safety_filter._trajectory
    check.workspace = None  # these cases test the tube's scoring; the workspace has its own test
    rng = np.random.default_rng(seed)
    human = rng.uniform(-1.0, 1.0, (count, 2))
    heading = rng.uniform(-np.pi, np.pi, count)
    robot = human + rng.uniform(0.4, 1.4, count)[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
    poses = np.c_[robot, rng.uniform(-np.pi, np.pi, count)]
    params = np.c_[human, rng.uniform(0.0, 1.0, count)]
    policy = rng.uniform(-2.0, 2.0, (count, 1))
    return check, poses, params, policy


def test_points_outside_the_tube_ball_are_clear_without_changing_the_others(hri):
    """The ball only adds clearance: with it, every path's margin is the network's own or higher,
    and it is the lowest network margin over the disc points inside the ball (recomputed here point
    by point from the network and the ball)."""
    check, poses, params, policy = _check_and_cases(hri)
    paths = np.broadcast_to(check.paths[None], (len(poses), *check.paths.shape))
    with_ball = check.worst_margins(poses, params, paths)
    ball, check.tube_ball = check.tube_ball, None
    try:
        network_only = check.worst_margins(poses, params, paths)
    finally:
        check.tube_ball = ball
    assert np.all(with_ball >= network_only - 1e-6)  # float32 sums round by batch size
    assert np.any(with_ball > network_only + 0.01), "the ball must clear some path the network alone does not"
    centres = check.motion.predict(poses, paths)[:, :, check.checked]  # (n, P, C, 2)
    points = centres[..., None, :] + check.disc  # (n, P, C, R, 2)
    ball_centres, radii = ball(params, check.times)
    inside = np.linalg.norm(points - ball_centres[:, None, None, None], axis=-1) <= radii[:, None, :, None]
    n, p, c, r = inside.shape
    tau = np.broadcast_to(check.times[None, None, :, None], inside.shape)
    beta = np.broadcast_to(params[:, None, None, None, :], (*inside.shape, params.shape[1]))
    values = check.query.value(points.reshape(-1, 2), beta.reshape(-1, params.shape[1]), horizon=tau.reshape(-1))
    margins = np.where(inside, values.reshape(inside.shape), np.inf).min(axis=3) - check.tolerance
    np.testing.assert_allclose(with_ball, margins.min(axis=2), rtol=0, atol=1e-6)


def test_the_staged_candidate_search_chooses_as_scoring_every_whole_disc(hri):
    """The centre bounds prune the search without changing its choice: the nearest candidate whose
    whole disc is clear, else the one with the largest worst margin, as a full scoring gives."""
    check, poses, params, policy = _check_and_cases(hri, count=96, seed=11)
    threshold = 0.0
    chosen, found = check._nearest_safe_candidates(poses, check._beta(poses, params), policy, threshold)
    every = check.worst_margins(poses, params, np.broadcast_to(check.paths[None], (len(poses), *check.paths.shape)))
    safe = every > threshold
    # a clear candidate was found exactly where one exists (away from float32 ties at the threshold)
    decided = np.abs(every.max(axis=1) - threshold) > 1e-6
    np.testing.assert_array_equal(found[decided], safe.any(1)[decided])
    distance = np.linalg.norm(check.paths[None, :, 0] - policy[:, None], axis=2)
    expected = np.where(safe.any(1), np.argmin(np.where(safe, distance, np.inf), 1), np.argmax(every, 1))
    assert 0 < safe.any(1).sum() < len(poses), "the cases must hold rows with and without a clear candidate"
    # the stages query other batches than the full scoring, and float32 sums round by batch size
    # (~1e-7): where two candidates tie that closely (every path shares its first point, so where
    # that point fails they all tie), either may be taken; any other difference is a wrong choice
    differ = np.flatnonzero(chosen[:, 0] != check.paths[expected, 0, 0])
    starts = check.paths[:, 0, 0]
    for row in differ:
        taken = every[row, starts == chosen[row, 0]].max()
        assert abs(taken - every[row, expected[row]]) <= 1e-6, (row, taken, every[row, expected[row]])
    assert len(differ) <= 0.05 * len(poses)


def test_the_learned_tube_lies_inside_the_physical_ball(hri):
    """Two descriptions agree: the ball from the human's top speed, and the tube learned from the HJI
    equation. 3 cm outside the ball, at every belief and time-to-go, V is clear of the tube."""
    system = safe_envs.scenarios.get_system("human_robot")
    rng = np.random.default_rng(2)
    angles = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], -1)
    query = hri.with_options(clamp_beta=True)
    for tau in (0.1, 0.5, 1.0, 1.5):
        params = np.c_[rng.uniform(-1.0, 1.0, (16, 2)), rng.uniform(0.0, 1.0, 16)]
        centres, radii = system.tube_ball(params, np.array([tau]))
        points = (centres[:, None] + (radii[:, :1, None] + 0.03) * ring).reshape(-1, 2)
        inside_box = np.all(np.abs(points) <= 2.0, axis=1)
        value = query.value(points[inside_box], np.repeat(params, 64, axis=0)[inside_box], horizon=tau)
        assert value.min() > 0.02, f"tau={tau}: the learned tube reaches {value.min():+.3f} outside the ball"


def test_agents_out_of_reach_of_the_ball_pass_as_the_full_check_passes_them(hri):
    """The reach test only skips work: with it switched off, every row (the far ones, which pass
    untouched, and the near ones) gets the same action and verdict, bit for bit."""
    check, poses, params, policy = _check_and_cases(hri, count=96, seed=3)
    rng_poses = np.random.default_rng(4)
    poses[:32, :2] = params[:32, :2] + rng_poses.uniform(1.8, 2.5, (32, 1)) * np.array([[0.6, 0.8]])
    far = ~check._within_reach(poses, check._beta(poses, params))
    assert far[:32].all() and not far[32:].any(), "the cases must hold rows out of reach and rows within it"
    actions, passed, clear = check.decide(poses, params, policy, 0.0)
    check._within_reach = lambda states, beta: np.ones(len(states), dtype=bool)
    try:
        every_actions, every_passed, every_clear = check.decide(poses, params, policy, 0.0)
    finally:
        del check._within_reach
    np.testing.assert_array_equal(actions, every_actions)
    np.testing.assert_array_equal(passed, every_passed)
    np.testing.assert_array_equal(clear, every_clear)
    assert clear[passed].all()  # a passing policy is itself a clear path
    assert passed[far].all() and not passed[~far].all()
