"""Recoverability judged against the tube the previous β predicted: where β holds the human's
position, the FRT from the old position one step longer contains the tube after a predicted
step, so a human who walks as the model predicts is no outside surprise; one who heads off
its arc still is."""

from __future__ import annotations

import numpy as np
import pytest

import safe_envs
from filters import load_value_function
from filters.guard.convention import CONVENTION_QUERY, entered_tube_by_beta_change, safety_convention

SAMPLES = 4000


@pytest.fixture(scope="module")
def human():
    vf = load_value_function("human_robot")
    env = safe_envs.get_scenario("human_robot").make_env(vf).unwrapped
    env.reset(seed=0)
    return vf, env


def _moves(env, heading: str, seed: int = 0):
    """Probe robot positions near random human positions, and the human's position one step on,
    along its predicted heading (towards its goal) or straight at the probe point (off its arc)."""
    rng = np.random.default_rng(seed)
    human = rng.uniform(-1.5, 1.5, (SAMPLES, 2))
    robot = human + rng.uniform(-1.3, 1.3, (SAMPLES, 2))
    target = np.asarray(env.human_goal, dtype=np.float64) if heading == "goal" else robot
    direction = target - human
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return human, robot, human + 0.6 * env.dt * direction


def test_the_human_env_declares_one_step_and_the_others_none(human):
    vf, env = human
    convention = safety_convention(vf, env)
    assert convention.prediction_step == pytest.approx(env.dt)
    assert convention.predicted_horizon(env.lookahead, vf.horizon) == pytest.approx(env.lookahead + env.dt)
    assert convention.predicted_horizon(vf.horizon - 0.01, vf.horizon) == pytest.approx(vf.horizon)  # at most T
    vector = safe_envs.get_scenario("human_robot").make_vector_env(2, vf).unwrapped
    assert vector.predicted_tube_step == pytest.approx(env.dt)
    air3d = safe_envs.get_scenario("air3d").make_env(load_value_function("air3d")).unwrapped
    assert safety_convention(load_value_function("air3d"), air3d).prediction_step == 0.0


def test_a_predicted_step_of_the_human_puts_no_state_in_the_tube(human):
    """Along the predicted heading at a belief held fixed, no probe is outside the predicted tube
    and inside the new one; the tube of the old position at the same time-to-go flags some."""
    vf, env = human
    convention = safety_convention(vf, env)
    query = vf.with_options(**CONVENTION_QUERY)
    old_human, robot, new_human = _moves(env, "goal")
    belief = np.random.default_rng(1).uniform(0.0, 1.0, (SAMPLES, 1))
    old_beta, new_beta = np.hstack([old_human, belief]), np.hstack([new_human, belief])
    new = convention.margins(query.value(robot, new_beta, horizon=env.lookahead))
    same = convention.margins(query.value(robot, old_beta, horizon=env.lookahead))
    predicted = convention.margins(
        query.value(robot, old_beta, horizon=convention.predicted_horizon(env.lookahead, vf.horizon))
    )
    assert entered_tube_by_beta_change(predicted, new).sum() == 0
    assert entered_tube_by_beta_change(same, new).sum() >= 0.002 * SAMPLES  # what the old rule counted


def test_a_step_off_the_arc_is_still_a_surprise(human):
    """At full belief, a human who steps straight at the robot puts probes inside the new tube
    that lay outside the predicted one: those episodes stop being recoverable."""
    vf, env = human
    convention = safety_convention(vf, env)
    query = vf.with_options(**CONVENTION_QUERY)
    old_human, robot, new_human = _moves(env, "robot")
    belief = np.ones((SAMPLES, 1))
    new = convention.margins(query.value(robot, np.hstack([new_human, belief]), horizon=env.lookahead))
    predicted = convention.margins(
        query.value(
            robot, np.hstack([old_human, belief]), horizon=convention.predicted_horizon(env.lookahead, vf.horizon)
        )
    )
    assert entered_tube_by_beta_change(predicted, new).sum() >= 0.002 * SAMPLES
