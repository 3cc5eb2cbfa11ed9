"""The shipped human–robot FRT model: agreement with a 2D grid solve, and the tube's response to confidence."""

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.validation import compare_with_grid

torch.set_num_threads(1)
MIN_IOU, MAX_FALSE_SAFE = 0.8, 0.03  # the 201×201 benchmark: IoU 0.83–1.00, false-safe ≤ 1.8 %
pytest.importorskip("hj_reachability", reason="needs the 'verify' extra")


@pytest.mark.parametrize("params", [(-1.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.5, -0.5, 0.9)])
def test_frt_agrees_with_the_grid_solver(params):
    from filters.grid_solver import solve_brt_on_grid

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


def test_detour_demo_adaptive_robot_keeps_clear_where_the_nominal_one_collides():
    from filters.demos import human_robot_demo

    runs = human_robot_demo(load_value_function("human_robot"), seeds=16)
    collisions = {mode: sum(r.collided for r in rollouts) for mode, rollouts in runs.items()}
    assert collisions["none"] == 16, "without a filter the robot's path crosses the human's"
    assert collisions["nominal"] >= 3, "a filter that keeps b = 1 must be caught by the detour"
    assert collisions["adaptive"] == 0
    # the detour is seen: the belief collapses in most walks (in the others the robot is home first)
    assert sum(r.series("belief").min() < 0.05 for r in runs["adaptive"]) >= 8
    for nominal in runs["nominal"]:
        assert np.all(nominal.series("beta_used")[:, 2] == 1.0)
        if nominal.collided:
            # the nominal collisions happen during the detour, while the evidence says "not confident"
            assert nominal.series("belief")[-1] < 0.5
