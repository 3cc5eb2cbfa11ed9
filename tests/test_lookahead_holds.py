"""The look-ahead's replacement by held candidates (filters.guard.lookahead_holds, issue #46).

Near a wall a cart's true V is flat in the speed, so one look-ahead step cannot tell braking from
coasting, and a learned V's spurious rise in the speed picks coasting; held for longer, coasting
drifts into the wall and braking keeps clear. The holds only choose among replacements: the policy's
own action passes or fails by one step, as before.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from filters import SafetyFilter, load_value_function
from filters.guard.config import FilterConfig
from filters.guard.convention import SafetyConvention
from filters.guard.lookahead_holds import HOLD_STEPS, held_scores


class BumpedValue:
    """The cart's true V plus a spurious rise in the speed, 0.06 v for v in [−0.3, 0.1] (a learned
    V had one near the wall, issue #46): what the look-ahead's queries need of a value function."""

    horizon = 2.0

    def __init__(self, module):
        self.module = module

    def check_horizon(self, horizon, count=None):
        return self.horizon if horizon is None else horizon

    def trusted_value(self, states, tau, params):
        return self.module.analytic_value(states, params[:, 0]) + 0.06 * np.clip(states[:, 1], -0.3, 0.1)


def _decision(module, hold: bool, threshold: float = 0.03) -> SimpleNamespace:
    """At the threshold 0.03 no candidate keeps the one-step margin at the test's state (its
    candidates score 0.018–0.023 after one step), so the held paths choose."""
    system = module.GustyCart()
    convention = SafetyConvention(sign=1.0, threshold=threshold)
    return SimpleNamespace(
        system=system,
        value_function=BumpedValue(module),
        convention=convention,
        threshold=convention.threshold,
        lookahead_time=0.05,
        config=FilterConfig(hold_replacement=hold),
    )


def test_holding_the_candidates_brakes_where_one_step_coasts_on_a_bump(gusty_cart) -> None:
    states, params = np.array([[0.976, 0.05]]), np.array([[0.05]])
    controls = np.array([[[-1.0], [0.0], [1.0]]])
    disturbances = np.array([[[-0.05], [0.0], [0.05]]])
    one = _decision(gusty_cart, hold=True)
    h = one.lookahead_time
    successors = states[:, None, None, :] + h * np.stack(
        [np.broadcast_to(states[0, 1], (1, 3, 3)), controls[:, :, None, 0] + disturbances[:, None, :, 0]], axis=-1
    )
    one_step = one.value_function.trusted_value(successors.reshape(-1, 2), None, np.full((9, 1), 0.05)).reshape(1, 3, 3)
    assert controls[0, np.argmax(one_step.min(axis=2)[0]), 0] == 0.0  # one step coasts on the bump
    held = held_scores(one, states, params, controls, disturbances, None, one_step)
    assert controls[0, np.argmax(held[0]), 0] == -1.0  # held, braking wins
    assert np.all(held <= one_step.min(axis=2) + 1e-12)  # the one step's successor is on the held paths
    assert one_step.min(axis=2).max() <= one.threshold  # no candidate keeps the margin: the holds choose
    off = held_scores(_decision(gusty_cart, hold=False), states, params, controls, disturbances, None, one_step)
    np.testing.assert_array_equal(off, one_step.min(axis=2))
    # where a candidate keeps the one-step margin, its one-step choice stands
    lower = _decision(gusty_cart, hold=True, threshold=1e-3)
    assert one_step.min(axis=2).max() > lower.threshold
    kept = held_scores(lower, states, params, controls, disturbances, None, one_step)
    np.testing.assert_array_equal(kept, one_step.min(axis=2))


@pytest.mark.parametrize("scenario", ["air3d", "three_vehicle", "rocket_landing"])
def test_the_default_filter_scores_holds_for_every_failing_row(scenario) -> None:
    """Shipped models: the held paths' scores are at most the one-step ones, for a receding filter
    and one with a deadline per row; a filter that keeps inside its tube (the rocket's reach
    problem) scores one step alone."""
    vf = load_value_function(scenario)
    safety = SafetyFilter(vf)
    system = vf.system
    rng = np.random.default_rng(3)
    states = rng.uniform(system.state_low, system.state_high, (64, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (64, system.beta_dim))
    gradient = None if safety.gradient_free else vf.value_and_gradient(states, params)[1]
    controls, disturbances = safety._candidate_inputs(states, params, gradient, None)
    for horizon in (None, rng.uniform(0.0, vf.horizon, 64)):
        one_step = safety._successor_margins(states, params, controls, disturbances, horizon)
        held = held_scores(safety, states, params, controls, disturbances, horizon, one_step)
        assert held.shape == controls.shape[:2]
        assert np.all(held <= one_step.min(axis=2) + 1e-12)
        none_pass = one_step.min(axis=2).max(axis=1) <= safety.threshold
        if safety.sign < 0:
            np.testing.assert_array_equal(held, one_step.min(axis=2))
        else:
            assert none_pass.any() and (~none_pass).any()
            np.testing.assert_array_equal(held[~none_pass], one_step.min(axis=2)[~none_pass])
            assert np.any(held[none_pass] < one_step.min(axis=2)[none_pass] - 1e-6)  # a held path dips lower
    assert max(HOLD_STEPS) * safety.lookahead_time <= vf.horizon
