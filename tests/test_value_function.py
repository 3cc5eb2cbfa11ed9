"""The value-function API: shapes, physical-unit gradients, optimal inputs and clear errors."""

import copy
import json
import pickle
import shutil

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.model.value_function import METADATA_FILE, WEIGHTS_FILE, QueryOptions
from filters.training import TrainConfig, Trainer, export_model

torch.set_num_threads(1)


@pytest.fixture(scope="module", params=["air3d", "human_robot"])
def scenario_vf(request):
    """A shipped model: Air3D (raw β) and human–robot (β read through the arc's width)."""
    return load_value_function(request.param)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A small Air3D network trained for a few steps: enough to exercise the API."""
    root = tmp_path_factory.mktemp("tiny")
    config = TrainConfig("air3d", hidden_width=32, hidden_layers=2, steps=20, batch_size=256, checkpoint_minutes=60)
    trainer = Trainer(config, root / "run")
    summary = trainer.train(progress=False)
    return export_model(trainer, root / "model", summary)


def test_shapes_and_metadata(tiny_model):
    vf = load_value_function(tiny_model)
    states = np.random.default_rng(0).uniform(-1, 1, (7, 3))
    assert vf.value(states, [0.5]).shape == (7,)
    assert vf.value(states, np.full((7, 1), 0.5)).shape == (7,)
    assert vf.gradient(states, [0.5]).shape == (7, 3)
    assert vf.optimal_control(states, [0.5]).shape == (7, 1)
    assert vf.optimal_disturbance(states, [0.5]).shape == (7, 1)
    assert vf.scenario == "air3d" and vf.horizon == 1.0
    assert vf.state_names == ("x1", "x2", "x3")
    assert vf.beta_bounds.tolist() == [[-1.5, 1.5]]
    assert vf.metadata["scenario"] == "air3d"
    assert vf.certified_level is None


def test_boundary_condition_holds_exactly_at_zero_time_to_go(tiny_model):
    vf = load_value_function(tiny_model)
    states = np.random.default_rng(1).uniform(-1, 1, (50, 3))
    expected = np.hypot(states[:, 0], states[:, 1]) - 0.25
    np.testing.assert_allclose(vf.value(states, [0.0], horizon=0.0), expected, atol=1e-5)


def test_gradient_is_in_physical_units(tiny_model):
    vf = load_value_function(tiny_model)
    states = np.random.default_rng(2).uniform(-0.8, 0.8, (20, 3))
    step = 1e-3
    for dim in range(3):
        shift = np.zeros(3)
        shift[dim] = step
        numeric = (vf.value(states + shift, [0.3]) - vf.value(states - shift, [0.3])) / (2 * step)
        np.testing.assert_allclose(vf.gradient(states, [0.3])[:, dim], numeric, atol=2e-2, rtol=2e-2)


def test_optimal_control_respects_the_beta_dependent_bound(tiny_model):
    vf = load_value_function(tiny_model)
    states = np.random.default_rng(3).uniform(-1, 1, (100, 3))
    for beta in (-1.5, 0.0, 1.5):
        u = vf.optimal_control(states, [beta])
        assert np.all(np.isclose(np.abs(u), 4 + beta, atol=1e-5) | (u == 0))


@pytest.mark.parametrize(
    ("states", "params", "message"),
    [
        (np.zeros((4, 2)), [0.0], "shape"),
        (np.zeros(3), [0.0], "shape"),
        (np.zeros((4, 3)), [0.0, 1.0], "params must have shape"),
        (np.zeros((4, 3)), np.zeros((3, 1)), "params must have shape"),
        (np.full((4, 3), np.nan), [0.0], "NaN"),
        (np.zeros((4, 3)), [np.nan], "NaN"),
        (np.zeros((4, 3)), [2.0], "outside the trained range"),
    ],
)
def test_bad_input_raises_a_clear_error(tiny_model, states, params, message):
    vf = load_value_function(tiny_model)
    with pytest.raises(ValueError, match=message):
        vf.value(states, params)


def test_out_of_range_beta_can_be_clamped(tiny_model):
    vf = load_value_function(tiny_model)
    states = np.zeros((2, 3)) + 0.5
    np.testing.assert_allclose(vf.with_options(clamp_beta=True).value(states, [9.0]), vf.value(states, [1.5]))
    with pytest.raises(ValueError, match="horizon"):
        vf.value(states, [0.0], horizon=2.0)


def test_trusted_queries_on_checked_inputs_give_the_checked_query(scenario_vf):
    """The pieces a caller that asks many points per β uses (the trajectory check): β checked
    once (clamped under the options as a query clamps it), the states checked against the box,
    β's network reading kept: the same V as one checked query, bit for bit."""
    vf = scenario_vf.with_options(clamp_beta=True, outside_states="clamp")
    system = vf.system
    rng = np.random.default_rng(0)
    params = rng.uniform(system.beta_low - 0.2, system.beta_high + 0.2, (40, system.beta_dim))
    states = rng.uniform(system.state_low - 0.3, system.state_high + 0.3, (40, system.state_dim))
    tau = rng.uniform(0.0, vf.horizon, 40)
    beta = vf.checked_beta(params, 40)
    np.testing.assert_array_equal(beta, np.clip(params, system.beta_low, system.beta_high))
    encoded = vf.encoded_beta(beta)
    trusted = vf.trusted_value(vf.checked_states(states), tau, beta, encoded)
    np.testing.assert_array_equal(trusted, vf.value(states, params, horizon=tau))
    with pytest.raises(ValueError, match="outside the trained range"):
        scenario_vf.checked_beta(params, 40)


def test_a_view_with_other_options_shares_the_network_and_its_numpy_copy(tiny_model):
    vf = load_value_function(tiny_model)
    query = vf.with_options(clamp_beta=True, outside_states="extrapolate")
    assert query.options == QueryOptions(clamp_beta=True, outside_states="extrapolate")
    assert vf.options == QueryOptions()  # the viewed value function keeps its own options
    assert query.network is vf.network and query.numpy_network is vf.numpy_network
    assert vf.with_options() is vf and query.with_options(clamp_beta=True) is query
    assert vf.with_options(clamp_beta=True, outside_states="extrapolate") is query  # asked again: the same view
    with pytest.raises(TypeError, match="clamp_beta must be True or False"):
        vf.with_options(clamp_beta=1, outside_states="extrapolate")  # equal to True, yet refused
    assert query.with_options(QueryOptions()).options == QueryOptions()
    states = np.zeros((2, 3)) + 0.5
    with pytest.raises(ValueError, match="with_options\\(clamp_beta=True\\)"):
        vf.value(states, [9.0])
    np.testing.assert_array_equal(query.value(states, [9.0]), vf.value(states, [1.5]))
    assert copy.deepcopy(query) is query  # immutable, like the value function itself
    assert "clamp_beta=True" in repr(query) and "options" not in repr(vf)


def test_a_pickled_view_shares_the_numpy_copy_of_the_value_function_it_views(tiny_model):
    vf = load_value_function(tiny_model)
    query = vf.with_options(clamp_beta=True)
    view, base = pickle.loads(pickle.dumps((query, vf)))
    assert view.numpy_network is base.numpy_network is not None and view.network is base.network
    assert view.options == query.options and base.options == QueryOptions()
    states = np.zeros((2, 3)) + 0.5
    np.testing.assert_array_equal(view.value(states, [9.0]), query.value(states, [9.0]))
    alone = pickle.loads(pickle.dumps(query))
    np.testing.assert_array_equal(alone.value(states, [9.0]), query.value(states, [9.0]))


def test_loading_errors_name_the_problem(tiny_model, tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        load_value_function("air4d")
    with pytest.raises(FileNotFoundError):
        load_value_function(tmp_path / "nowhere")
    copy = tmp_path / "copy"
    shutil.copytree(tiny_model, copy)
    with pytest.raises(ValueError, match="not 'rocket_landing'"):
        load_value_function(copy, expected_scenario="rocket_landing")
    # corrupt weights: the hash in the JSON no longer matches
    weights = copy / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:-16] + b"\0" * 16)
    with pytest.raises(ValueError, match="corrupt"):
        load_value_function(copy)
    # corrupt weights without a hash to catch it: safetensors itself refuses
    meta = json.loads((copy / METADATA_FILE).read_text())
    meta.pop("weights_sha256")
    (copy / METADATA_FILE).write_text(json.dumps(meta))
    weights.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        load_value_function(copy)
    (copy / METADATA_FILE).write_text("{ half a json")
    with pytest.raises(ValueError, match="metadata .* is corrupt"):
        load_value_function(copy)
    (copy / METADATA_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        load_value_function(copy)


def test_weights_of_another_network_shape_are_refused(tiny_model, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(tiny_model, copy)
    meta = json.loads((copy / METADATA_FILE).read_text())
    meta["network"]["hidden_width"] = 64
    (copy / METADATA_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="do not match the network"):
        load_value_function(copy)


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_the_one_state_checks_agree_with_the_batch_checks(scenario):
    """One state (the per-step path) is checked, wrapped and clamped on Python floats: the same
    arrays as the same state checked in a batch, and the same errors."""
    vf = load_value_function(scenario)
    system = vf.system
    rng = np.random.default_rng(4)
    width = system.state_high - system.state_low
    states = rng.uniform(system.state_low - 0.3 * width, system.state_high + 0.3 * width, (200, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (200, system.beta_dim))
    params[::7] = system.beta_high + 0.1  # outside: clamped
    query = vf.with_options(clamp_beta=True, outside_states="extrapolate")
    for row in range(len(states)):
        one, pair = states[row : row + 1], np.repeat(states[row : row + 1], 2, axis=0)
        one_beta, pair_beta = params[row : row + 1], np.repeat(params[row : row + 1], 2, axis=0)
        single = query._prepare(one, one_beta, None)
        batch = query._prepare(pair, pair_beta, None)
        assert np.array_equal(single[0], batch[0][:1]) and np.array_equal(single[2], batch[2][:1])
        assert vf.in_domain(one)[0] == vf.in_domain(pair)[0]
    with pytest.raises(ValueError, match="NaN or infinite"):
        vf.value(np.full((1, system.state_dim), np.nan), system.nominal_beta)
    with pytest.raises(ValueError, match="outside the trained range"):
        vf.value(np.zeros((1, system.state_dim)), system.beta_high + 0.1)
    assert (
        vf.in_domain(np.full((1, system.state_dim), np.nan))[0]
        == vf.in_domain(np.full((2, system.state_dim), np.nan))[0]
    )
