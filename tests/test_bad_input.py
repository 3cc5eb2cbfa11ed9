"""Bad input at every public boundary gets a clear error that names the argument; good input passes.

Tables of cases for the envs (constructors, reset options, actions), the value-function API,
model loading, the safety filter and the command lines.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import safe_envs
from filters import SafetyFilterWrapper, load_value_function

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["air3d", "human_robot", "rocket_landing", "three_vehicle"]
RESET_OPTION = {"air3d": "relative", "human_robot": "robot", "rocket_landing": "state", "three_vehicle": "state"}


def make(scenario: str, **kwargs) -> gym.Env:
    return gym.make(safe_envs.get_scenario(scenario).env_id, **kwargs)


# ----- envs ------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize(
    ("kwargs", "error", "names"),
    [
        ({"dt": 0.0}, ValueError, "dt"),
        ({"dt": -1.0}, ValueError, "dt"),
        ({"dt": float("nan")}, ValueError, "dt"),
        ({"dt": "fast"}, TypeError, "dt"),
        ({"max_time": -1.0}, ValueError, "max_time"),
        ({"max_time": float("inf")}, ValueError, "max_time"),
        ({"render_mode": "bogus"}, ValueError, "render_mode"),
        ({"beta_schedule": "sometimes"}, ValueError, "beta_schedule"),
    ],
)
def test_env_constructors_refuse_bad_settings(scenario, kwargs, error, names):
    with pytest.raises(error, match=names):
        make(scenario, **kwargs).reset(seed=0)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_env_reset_options_are_checked(scenario):
    env = make(scenario).unwrapped
    key = RESET_OPTION[scenario]
    size = env.reset_options[key]
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"teleport": 1})
    with pytest.raises(ValueError, match=key):
        env.reset(seed=0, options={key: np.zeros(size + 1)})
    with pytest.raises(ValueError, match=key):
        env.reset(seed=0, options={key: np.full(size, np.nan)})
    with pytest.raises(ValueError, match=key):
        env.reset(seed=0, options={key: "here"})
    with pytest.raises(TypeError, match="dict"):
        env.reset(seed=0, options=[1, 2])
    with pytest.raises(ValueError, match=f"reset option '{key}' has 1e\\+06"):
        env.reset(seed=0, options={key: np.full(size, 1e6)})


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("action", [np.nan, np.inf, -np.inf, "left", (), "shape"])
def test_env_step_refuses_bad_actions_naming_the_action(scenario, action):
    env = make(scenario).unwrapped
    env.reset(seed=0)
    dim = env.action_space.shape[0]
    if isinstance(action, float):
        action = np.full(dim, action)
    elif action == "shape":
        action = np.zeros(dim + 1)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_good_actions_of_any_numeric_kind_pass(scenario):
    env = make(scenario).unwrapped
    env.reset(seed=0)
    dim = env.action_space.shape[0]
    for action in (np.zeros(dim, np.float32), [0.0] * dim, np.zeros((1, dim)), tuple([0] * dim)):
        env.step(action)


# ----- the value-function API ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("states", "params", "horizon", "error", "names"),
    [
        (np.zeros((2, 3)), [0.0], "1", TypeError, "horizon"),
        (np.zeros((2, 3)), [0.0], np.array([0.5, 0.5, 0.5]), TypeError, "horizon"),  # one per state: 2, not 3
        (np.zeros((2, 3)), [0.0], True, TypeError, "horizon"),
        (np.zeros((2, 3)), [0.0], -0.1, ValueError, "horizon"),
        (np.zeros((2, 3)) + 1j, [0.0], None, TypeError, "states"),
        (np.array([[None, 1, 2]], dtype=object), [0.0], None, TypeError, "states"),
        ([[0.0, 0.0, 0.0], [0.0, 0.0]], [0.0], None, ValueError, "states"),
        ("0, 0, 0", [0.0], None, TypeError, "states"),
        (np.full((2, 3), 1e39), [0.0], None, ValueError, "float32"),
        (np.zeros((2, 3)), ["x"], None, TypeError, "params"),
        (np.zeros((2, 3)), [[0.0], [0.0], [0.0]], None, ValueError, "params"),
        (np.zeros((2, 3)), [2.0], None, ValueError, "beta"),
    ],
)
def test_value_function_queries_name_the_bad_argument(vf, states, params, horizon, error, names):
    with pytest.raises(error, match=names):
        vf.value(states, params, horizon=horizon)
    with pytest.raises(error, match=names):
        vf.value_and_gradient(states, params, horizon=horizon)


def test_value_function_accepts_every_good_form(vf):
    states = np.random.default_rng(0).uniform(-1, 1, (5, 3))
    reference = vf.value(states, [0.5])
    for good_states in (states.astype(np.float32), states.tolist()):
        for good_params in ([0.5], np.array([0.5], np.float32), np.full((5, 1), 0.5)):
            np.testing.assert_allclose(vf.value(good_states, good_params, horizon=1), reference, atol=1e-5)


def test_large_batches_are_evaluated_in_chunks_with_the_same_result(vf, monkeypatch):
    """On the CPU every query takes the numpy copy, which splits a batch of more than VALUE_CHUNK
    (V) or GRADIENT_CHUNK (V and ∇V) states into chunks for :func:`run_in_chunks`: patched down to
    64 (filters.model.numpy_network sizes the chunks, numpy_chunks their buffers), 300 states go
    in five chunks, and must give what one pass gives.

    Not bit for bit: the chunk pass folds each layer's bias into its matmul, where the one-pass
    (small-batch) path adds it apart, and its matmuls have another shape (BLAS may sum in another
    order), so V and ∇V (float32, |V| and |∇V| up to about 1 here) differ in their last bits, up to
    6e-8 and 4e-7 on the host this was written on. The tolerances, 1e-6 and 1e-5, allow ten times
    that; a chunk written to the wrong rows, or one left unwritten, is off by O(0.1)."""
    import filters.model.numpy_chunks as chunk_module
    import filters.model.numpy_network as network_module

    chunks: list[tuple[int, int]] = []
    run_in_chunks = network_module.run_in_chunks

    def counted(count, chunk, kernel):
        def kernel_counted(begin, end):
            chunks.append((begin, end))
            kernel(begin, end)

        run_in_chunks(count, chunk, kernel_counted)

    monkeypatch.setattr(network_module, "run_in_chunks", counted)
    states = np.random.default_rng(1).uniform(-1, 1, (300, 3))
    whole_value, whole = vf.value(states, [0.0]), vf.value_and_gradient(states, [0.0])
    assert chunks == []  # 300 states: one pass at the shipped sizes
    for module in (network_module, chunk_module):
        monkeypatch.setattr(module, "VALUE_CHUNK", 64)
        monkeypatch.setattr(module, "GRADIENT_CHUNK", 64)
    five = [(0, 64), (64, 128), (128, 192), (192, 256), (256, 300)]

    chunked_value = vf.value(states, [0.0])
    assert sorted(chunks) == five
    chunks.clear()
    chunked = vf.value_and_gradient(states, [0.0])
    assert sorted(chunks) == five
    np.testing.assert_allclose(chunked_value, whole_value, rtol=0, atol=1e-6)
    np.testing.assert_allclose(chunked[0], whole[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(chunked[1], whole[1], rtol=0, atol=1e-5)


def test_large_batches_on_an_accelerator_are_evaluated_in_chunks_with_the_same_result(monkeypatch):
    """Without the numpy copy (an accelerator's path, taken here on the CPU) torch evaluates V in
    chunks of ``value_function.CHUNK`` and V with ∇V in chunks of ``value_function.GRADIENT_CHUNK``:
    patched down to 64, 300 states go in five chunks. Each row goes through the same operations
    whatever the chunk; only the matmuls' row count differs, which BLAS may sum in another order:
    float32 rounding (bit for bit on the host this was written on), hence the same tolerances."""
    import filters.model.value_function as module

    torch_only = load_value_function("air3d")  # its own: the numpy copy is taken away
    torch_only.numpy_network = None
    states = np.random.default_rng(1).uniform(-1, 1, (300, 3))
    whole_value, whole = torch_only.value(states, [0.0]), torch_only.value_and_gradient(states, [0.0])
    monkeypatch.setattr(module, "CHUNK", 64)
    monkeypatch.setattr(module, "GRADIENT_CHUNK", 64)
    network = torch_only.network
    rows, chunk_sizes = [], []
    forward, value_and_state_gradient = network.forward, network.value_and_state_gradient
    monkeypatch.setattr(network, "forward", lambda *inputs: rows.append(len(inputs[0])) or forward(*inputs))

    def gradient_in_chunks(*inputs):
        chunk_sizes.append(inputs[-1])
        return value_and_state_gradient(*inputs)

    monkeypatch.setattr(network, "value_and_state_gradient", gradient_in_chunks)

    chunked_value, chunked = torch_only.value(states, [0.0]), torch_only.value_and_gradient(states, [0.0])
    assert rows == [64, 64, 64, 64, 44]
    assert chunk_sizes == [64]  # the network's loop: range(0, 300, 64), five chunks
    np.testing.assert_allclose(chunked_value, whole_value, rtol=0, atol=1e-6)
    np.testing.assert_allclose(chunked[0], whole[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(chunked[1], whole[1], rtol=0, atol=1e-5)


def test_a_nonsense_device_is_named():
    with pytest.raises(ValueError, match="device"):
        load_value_function("air3d", device="nonsense")


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (lambda meta: [meta], "JSON object"),
        (lambda meta: None, "JSON object"),
        (lambda meta: {**meta, "network": {**meta["network"], "hidden_width": -4}}, "hidden_width"),
        (lambda meta: {**meta, "network": {**meta["network"], "omega0": "thirty"}}, "omega0"),
        (lambda meta: {**meta, "network": {**meta["network"], "hidden_layers": 2.5}}, "hidden_layers"),
        (lambda meta: {k: v for k, v in meta.items() if k != "network"}, "network"),
        (lambda meta: {**meta, "scenario": "air4d"}, "unknown scenario"),
        (lambda meta: {**meta, "system": "air3d"}, "system"),
        (lambda meta: {**meta, "network": {**meta["network"], "param_encoding": "log"}}, "param_encoding"),
        (lambda meta: {**meta, "network": {**meta["network"], "width": 64}}, "unknown key 'width' in the 'network'"),
    ],
)
def test_a_malformed_model_json_names_the_file_and_the_field(tmp_path, edit, names):
    copy = tmp_path / "model"
    shutil.copytree(ROOT / "trained_models" / "air3d", copy)
    meta = json.loads((copy / "model.json").read_text())
    (copy / "model.json").write_text(json.dumps(edit(meta)))
    with pytest.raises(ValueError, match=names):
        load_value_function(copy)


# ----- the safety filter -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "error", "names"),
    [
        ({"threshold": float("nan")}, ValueError, "threshold"),
        ({"threshold": "high"}, TypeError, "threshold"),
        ({"nominal_beta": [5.0]}, ValueError, "outside the trained range"),
        ({"nominal_beta": [0.0, 1.0]}, ValueError, "nominal_beta"),
        ({"nominal_beta": [float("nan")]}, ValueError, "nominal_beta"),
        ({"blend_width": float("nan"), "smoothing": "blend"}, ValueError, "blend_width"),
        ({"cbf_rate": -1.0, "smoothing": "cbf"}, ValueError, "cbf_rate"),
        ({"mode": "paranoid"}, ValueError, "mode"),
        ({"smoothing": "lots"}, ValueError, "smoothing"),
    ],
)
def test_the_wrapper_refuses_bad_settings_at_construction(vf, kwargs, error, names):
    with pytest.raises(error, match=names):
        SafetyFilterWrapper(make("air3d", value_function=vf), vf, **kwargs)


@pytest.mark.parametrize("value_function", [None, "air3d", 3.0])
def test_the_wrapper_needs_a_value_function_object(value_function):
    with pytest.raises(TypeError, match="value_function"):
        SafetyFilterWrapper(make("air3d"), value_function)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_a_non_finite_policy_action_never_reaches_the_env(scenario):
    vf = load_value_function(scenario)
    env = SafetyFilterWrapper(safe_envs.get_scenario(scenario).make_env(vf), vf)
    env.reset(seed=0)
    dim = env.action_space.shape[0]
    for bad in (np.full(dim, np.nan), np.full(dim, np.inf)):
        _, _, terminated, truncated, info = env.step(bad.astype(np.float32))
        assert info["invalid_action"] and info["filter_active"]
        assert np.all(np.isfinite(info["applied_action"]))
        assert np.all(np.isfinite(info["state"]))
        if terminated or truncated:
            env.reset(seed=1)


def test_the_wrapper_passes_gymnasiums_checker_and_records_its_arguments(vf):
    from gymnasium.utils.env_checker import check_env

    env = SafetyFilterWrapper(make("air3d", value_function=vf), vf, mode="nominal")
    check_env(env, skip_render_check=True)
    assert env.spec.additional_wrappers[-1].kwargs["mode"] == "nominal"


# ----- command lines ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("module", "argv"),
    [
        ("filters.assurance.evaluate", ["--episodes", "0"]),
        ("filters.assurance.evaluate", ["--batch-size", "0"]),
        ("filters.assurance.evaluate", ["--threshold", "nan"]),
        ("filters.assurance.evaluate", ["--max-time", "-1"]),
        ("filters.assurance.evaluate", ["--scenario", "air4d"]),
        ("filters.assurance.verify", ["air3d", "--samples", "0"]),
        ("filters.assurance.verify", ["air3d", "--dt", "0"]),
        ("filters.assurance.verify", ["air3d", "--dt", "-0.01"]),
        ("filters.assurance.verify", ["air4d"]),
        ("filters.rl.train_agent", ["--out", "unused", "--n-envs", "0"]),
        ("filters.rl.train_agent", ["--out", "unused", "--timesteps", "-5"]),
        ("filters.rl.train_agent", ["--out", "unused", "--threshold", "nan"]),
        ("filters.demos.__main__", ["air3d", "--seeds", "0"]),
    ],
)
def test_command_lines_refuse_bad_arguments_with_a_usage_error(module, argv, capsys):
    import importlib

    with pytest.raises(SystemExit) as exit_info:
        importlib.import_module(module).main(argv)
    assert exit_info.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_states_outside_the_trained_box_raise_unless_clamped_or_extrapolated(vf):
    outside = np.array([[1.5, 0.0, 0.0], [0.2, 0.1, 7.0]])  # x1 beyond [−1, 1]; an angle of 7 rad is fine
    with pytest.raises(ValueError, match="x1=1.5 is outside the trained box"):
        vf.value(outside, [0.0])
    clamped = vf.with_options(outside_states="clamp").value(outside, [0.0])
    np.testing.assert_allclose(clamped[0], vf.value(np.array([[1.0, 0.0, 0.0]]), [0.0])[0], atol=1e-6)
    assert np.isfinite(vf.with_options(outside_states="extrapolate").value(outside, [0.0])).all()
    assert vf.in_domain(outside).tolist() == [False, True]
    edge = np.array([[np.nextafter(np.float32(1), np.float32(2)), 0.0, 0.0]], np.float32)  # 1.0000001: the edge
    assert vf.value(edge, [0.0])[0] == vf.value(np.array([[1.0, 0.0, 0.0]]), [0.0])[0]
    with pytest.raises(ValueError, match="outside_states"):
        vf.with_options(outside_states="ignore")


@pytest.mark.parametrize(
    ("options", "changes", "error", "names"),
    [
        (None, {"outside_states": "ignore"}, ValueError, "outside_states must be one of"),
        (None, {"outside_states": None}, ValueError, "outside_states must be one of"),
        (None, {"clamp_beta": "yes"}, TypeError, "clamp_beta must be True or False"),
        (None, {"clamp_beta": 1}, TypeError, "clamp_beta must be True or False"),
        (None, {"clamp_states": True}, TypeError, "unknown query option 'clamp_states'"),
        ({"clamp_beta": True}, {}, TypeError, "options must be a QueryOptions"),
    ],
)
def test_bad_query_options_are_named_when_the_view_is_made(vf, options, changes, error, names):
    with pytest.raises(error, match=names):
        vf.with_options(options, **changes)


def test_query_methods_take_no_option_keywords(vf):
    with pytest.raises(TypeError, match="clamp_beta"):
        vf.value(np.zeros((1, 3)), [0.0], clamp_beta=True)
    with pytest.raises(TypeError, match="outside_states"):
        vf.optimal_disturbance(np.zeros((1, 3)), [0.0], outside_states="extrapolate")
