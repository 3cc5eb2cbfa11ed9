"""The shipped human–robot FRT model: agreement with a 2D grid solve, and the tube's response to confidence."""

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.grid_agreement import compare_with_grid

torch.set_num_threads(1)
MIN_IOU, MAX_FALSE_SAFE = 0.8, 0.03  # the 201×201 benchmark: IoU 0.83–1.00, false-safe ≤ 1.8 %
pytest.importorskip("hj_reachability", reason="needs the 'verify' extra")


@pytest.mark.parametrize("params", [(-1.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.5, -0.5, 0.9)])
def test_frt_agrees_with_the_grid_solver(params):
    from filters.assurance.grid_solver import solve_brt_on_grid

    vf = load_value_function("human_robot")
    solution = solve_brt_on_grid(vf.system, params, (81, 81), [-2.5, -2.5], [2.5, 2.5])
    metrics = compare_with_grid(vf, solution)
    assert metrics["iou"] >= MIN_IOU, metrics
    assert metrics["false_safe"] <= MAX_FALSE_SAFE, metrics


def test_frt_widens_as_confidence_drops_and_grows_with_time():
    vf = load_value_function("human_robot")
    points = np.random.default_rng(0).uniform(-2, 2, (50_000, 2))
    volumes = [np.mean(vf.value(points, [-1.0, 0.0, belief]) < 0) for belief in (1.0, 0.75, 0.5, 0.25, 0.0)]
    assert np.all(np.diff(volumes) > 0), volumes
    growth = [np.mean(vf.value(points, [0.0, 0.0, 0.5], horizon=tau) < 0) for tau in (0.0, 0.5, 1.0, 1.5)]
    assert np.all(np.diff(growth) > 0), growth
    # at τ = 0 the tube is the initial disc of radius 0.1 around the human
    assert growth[0] == pytest.approx(np.pi * 0.1**2 / 16, rel=0.15)


def test_detour_demo_adaptive_robot_keeps_clear_of_the_detour_that_the_nominal_one_cuts_close():
    from filters.demos import human_robot_demo

    runs = human_robot_demo(load_value_function("human_robot"), seeds=8)
    collisions = {mode: sum(r.collided for r in rollouts) for mode, rollouts in runs.items()}
    assert collisions["none"] == 8, "without a filter the goal-seeking robot's path crosses the human's"
    assert collisions["adaptive"] == 0 and collisions["nominal"] == 0, collisions
    assert all(r.flag("goal_reached") for mode in ("nominal", "adaptive") for r in runs[mode])
    # the trajectory check keeps even the nominal robot (tube at b = 1) clear here; the adaptive one,
    # whose tube widens with the detour, keeps at least as far in every walk and farther on average
    closest = {mode: np.array([r.min_distance for r in rollouts]) for mode, rollouts in runs.items()}
    assert np.all(closest["adaptive"] >= closest["nominal"] - 0.005), closest
    assert closest["adaptive"].mean() > closest["nominal"].mean() + 0.01, closest
    # the detour is seen: the belief collapses in most walks (in the others the robot is home first)
    assert sum(r.series("belief").min() < 0.05 for r in runs["adaptive"]) >= 4
    for nominal in runs["nominal"]:
        assert np.all(nominal.series("beta_used")[:, 2] == 1.0)


def test_disagreement_locations_name_the_front_and_the_back_of_the_walk():
    """A truth disc ahead of the human and a model disc shifted back: the missed cells form a
    crescent ahead (small angles off the bearing to the goal, 0.6–0.8 m out), the extra ones a
    crescent behind, and both are at most the 0.1 m shift deep."""
    from filters.assurance.grid_agreement import frt_disagreement_locations
    from safe_envs import get_system

    system = get_system("human_robot")
    human = np.array([0.0, 0.0])
    bearing = np.array(system.goal) - human
    bearing /= np.linalg.norm(bearing)
    axis = np.linspace(-1.5, 1.5, 301)
    states = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    truth = np.linalg.norm(states - 0.3 * bearing, axis=1) - 0.5  # a disc of 0.5 m centred 0.3 m ahead
    model = np.linalg.norm(states - 0.2 * bearing, axis=1) - 0.5  # the same disc 0.1 m further back
    where = frt_disagreement_locations(system, (*human, 1.0), states, truth, model)
    assert where["missed_angle"] < 30 and where["extra_angle"] > 110  # crescents: thickest on the axis
    assert 0.6 < where["missed_from_human"] <= 0.8 and 0.2 <= where["extra_from_human"] < 0.4
    assert 0 < where["missed_depth"] <= 0.1 + 1e-9 and 0 < where["extra_depth"] <= 0.1 + 1e-9
    assert where["missed_near_goal"] == 0 and where["tube_near_goal"] == 0  # the goal is 1.8 m away
