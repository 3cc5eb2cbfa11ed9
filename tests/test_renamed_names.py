"""The 0.1 names of β and of the opponent (safe_envs/deprecation.py): β is ``beta`` in every public
name now, and each old name still works through 0.2, with a DeprecationWarning that names the new
one. The library itself uses none of them."""

from __future__ import annotations

import dataclasses
import io
import tokenize
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from filters import SafetyFilter
from safe_envs.systems import Box, ControlAffineSystem

ROOT = Path(__file__).resolve().parents[1]
OLD_ATTRIBUTES = (
    "param_names",
    "param_bounds",
    "param_low",
    "param_high",
    "param_dim",
    "nominal_params",
    "nominal_params_batch",
    "pursuer_mode",
    "params_used",
    "planning_params",
    "checked_params",
    "encoded_params",
    "clamp_params",
    "params_within_reach_of_opponent",
)


def _speed_high(state, beta):
    return beta[..., 0:1]


def test_a_system_written_with_the_old_class_attribute_names_still_describes_itself():
    with pytest.warns(DeprecationWarning) as caught:

        @dataclasses.dataclass(eq=False)
        class OldStyleLine(ControlAffineSystem):
            """A 1-D system written with 0.1's class attribute names, as a plugin of 0.1 would be."""

            name = "old_style_line"
            state_names = ("x",)
            param_names = ("speed",)
            control_names = ("u",)
            state_bounds = ((-1.0, 1.0),)
            param_bounds = ((0.5, 1.5),)
            nominal_params = (1.0,)
            horizon = 1.0
            problem = "avoid"

            def __post_init__(self) -> None:
                self.control_set = Box(low=lambda s, b: -_speed_high(s, b), high=_speed_high, dim=1)

            def drift(self, state, beta):
                return state * 0.0

            def control_matrix(self, state, beta):
                return np.ones(state.shape + (1,))

            def target(self, state, beta):
                return np.abs(state[..., 0]) - 0.2

    assert {str(w.message).split(":")[-1].strip() for w in caught} == {
        "use beta_names",
        "use beta_bounds",
        "use nominal_beta",
    }
    assert all(w.filename == __file__ for w in caught)  # the warning points at the class statement
    system = OldStyleLine()
    assert system.beta_names == ("speed",) and system.nominal_beta == (1.0,)
    assert list(system.beta_low) == [0.5] and list(system.beta_high) == [1.5] and system.beta_dim == 1
    assert system.describe()["param_names"] == ["speed"]  # the file format's keys stay
    with pytest.warns(DeprecationWarning, match="use beta_low"):
        assert list(system.param_low) == [0.5]  # an old name the class did not write: the base's alias


def test_the_value_functions_old_names_warn_and_answer_as_the_new_ones(vf):
    states, beta = np.zeros((3, 3)), np.full((3, 1), 1.0)
    with pytest.warns(DeprecationWarning, match=r"value\(params=...\) is deprecated .* use beta="):
        old = vf.value(states, params=beta)
    np.testing.assert_array_equal(old, vf.value(states, beta=beta))
    with pytest.raises(TypeError, match="both params= and beta="):
        vf.value(states, params=beta, beta=beta)
    with pytest.warns(DeprecationWarning, match="use beta_bounds"):
        np.testing.assert_array_equal(vf.param_bounds, vf.beta_bounds)
    with pytest.warns(DeprecationWarning, match="use clamp_beta="):
        view = vf.with_options(clamp_params=True)
    assert view.options.clamp_beta is True
    assert view.value(states, np.full((3, 1), 9.0)).shape == (3,)  # clamped, not refused


def test_the_envs_and_the_filters_old_names_warn_and_answer_as_the_new_ones(vf):
    env = gym.make("ParamHumanRobot-v0").unwrapped
    env.reset(seed=0)
    with pytest.warns(DeprecationWarning, match=r"nominal_filter_beta\(\)"):
        np.testing.assert_array_equal(env.nominal_params(), env.nominal_filter_beta())
    assert env.nominal_filter_beta()[2] == 1.0 and not np.array_equal(env.nominal_filter_beta(), env.nominal_beta)
    air3d = gym.make("ParamAir3D-v0", value_function=vf).unwrapped
    with pytest.warns(DeprecationWarning, match="use opponent_mode"):
        assert air3d.pursuer_mode == air3d.opponent_mode == "worst_case"
    vector = gym.make_vec("ParamAir3D-v0", 2, vectorization_mode="vector_entry_point")
    with pytest.warns(DeprecationWarning, match=r"nominal_filter_betas\(\)"):
        np.testing.assert_array_equal(vector.unwrapped.nominal_params_batch(), vector.unwrapped.nominal_filter_betas())
    safety = SafetyFilter(vf, mode="nominal")
    air3d.reset(seed=0)
    with pytest.warns(DeprecationWarning, match=r"beta_used\(\)"):
        np.testing.assert_array_equal(safety.params_used(air3d), safety.beta_used(air3d))


def test_a_filtered_episode_of_every_scenario_raises_no_deprecation_warning():
    """The library's own code uses the new names only (a warning here is one it would show users)."""
    from filters import SafetyFilterWrapper, load_value_function

    for scenario in safe_envs.scenario_names():
        spec = safe_envs.get_scenario(scenario)
        model = load_value_function(scenario)
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            env = SafetyFilterWrapper(spec.make_env(model), model)
            env.reset(seed=1)
            for _ in range(3):
                env.step(env.action_space.sample())


def test_the_packages_use_no_old_name_outside_their_aliases():
    """Outside the alias definitions (``old = renamed_…("old", …)``) no module of the packages names
    an old name in its code (its NAME tokens: strings, such as the file format's keys, are free)."""
    found = []
    for package in ("filters", "safe_envs"):
        for path in (ROOT / package).rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
            for i, token in enumerate(tokens):
                if token.type != tokenize.NAME or token.string not in OLD_ATTRIBUTES:
                    continue
                alias = tokens[i + 1].string == "=" and tokens[i + 2].string.startswith("renamed_")
                if not alias:
                    found.append(f"{path.relative_to(ROOT)}:{token.start[0]}: {token.line.strip()}")
    assert not found, "\n".join(found)
