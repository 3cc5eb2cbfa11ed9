"""The shipped rocket-landing reach model: symmetry of the problem, the drifting-pad demo, rollouts."""

import numpy as np
import pytest
import torch

from filters import load_value_function

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def vf():
    return load_value_function("rocket_landing")


def test_reach_set_moves_with_the_pad(vf):
    # the dynamics do not depend on y and the target depends on y − β only: V(y; β) = V(y − β; 0)
    rng = np.random.default_rng(0)
    states = rng.uniform(vf.system.state_low, vf.system.state_high, (20_000, 6))
    states[:, 0] = rng.uniform(-100, 100, len(states))
    pads = rng.uniform(-20, 20, (len(states), 1))
    shifted = states.copy()
    shifted[:, 0] -= pads[:, 0]
    reachable = vf.value(states, pads) < 0
    reachable_shifted = vf.value(shifted, np.zeros_like(pads)) < 0
    assert np.mean(reachable == reachable_shifted) > 0.97


def test_the_pad_itself_is_reached_at_once_and_far_states_are_not(vf):
    # on the pad (inside the target) V ≤ l < 0 at any τ; 140 m above it and climbing at 200 m/s,
    # one second cannot bring the rocket down to 20 m
    on_pad = np.array([[-15.0, 15.0, 0.0, 0.0, -5.0, 0.0]])
    assert vf.value(on_pad, [-15.0])[0] < 0
    climbing = np.array([[0.0, 140.0, 0.0, 0.0, 200.0, 0.0]])
    assert vf.value(climbing, [0.0])[0] > 0


def test_drifting_pad_demo_adaptive_lands_and_nominal_misses(vf):
    from filters.demos import run_rocket_drift

    adaptive, nominal = run_rocket_drift(vf, "adaptive"), run_rocket_drift(vf, "nominal")
    assert adaptive.flag("landed") and not adaptive.flag("crash")
    assert not nominal.flag("landed")
    # both saw the same pad; it slid by about 20 m
    assert adaptive.series("beta")[-1, 0] < -15 and nominal.series("beta")[-1, 0] < -15
