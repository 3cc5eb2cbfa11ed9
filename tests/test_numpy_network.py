"""The torch-free NumpyValueNetwork against the torch ValueNetwork it copies, on all four shipped models."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import filters
from filters import load_value_function
from filters.model.blas_threads import BlasThreadLimit, numpy_blas_limit
from filters.model.chunk_pool import run_in_chunks, worker_count
from filters.model.numpy_network import GRADIENT_CHUNK, MEMO_ENTRIES, MEMO_ROWS, VALUE_CHUNK, NumpyValueNetwork

SCENARIOS = ("air3d", "rocket_landing", "human_robot", "three_vehicle")
ROOT = Path(filters.__file__).resolve().parent.parent
POINTS = 256


@pytest.fixture(scope="module", params=SCENARIOS)
def model(request):
    vf = load_value_function(request.param)
    return vf, NumpyValueNetwork.from_network(vf.network)


def sample(vf, count: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States, τ and β uniform in the model's trained ranges."""
    system, rng = vf.system, np.random.default_rng(seed)
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    tau = rng.uniform(0.0, system.horizon, count)
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    return states, tau, params


def torch_value_and_gradient(network, states, tau, params, dtype):
    """V and ∂V/∂x of the torch network (a copy in ``dtype``) by autograd, as float64 numpy."""
    network = copy.deepcopy(network).to(dtype)
    state = torch.tensor(states, dtype=dtype, requires_grad=True)
    value = network(state, torch.tensor(tau, dtype=dtype), torch.tensor(params, dtype=dtype))
    (gradient,) = torch.autograd.grad(value.sum(), state)
    return value.detach().double().numpy(), gradient.double().numpy()


def target_gradient_autograd(system, states, params) -> np.ndarray:
    """∇ of V(·, 0) (l, or max(l, g) for reach-avoid) by torch autograd in float64: the exact
    one-sided derivative, also at kinks."""
    state = torch.tensor(states, requires_grad=True)
    (gradient,) = torch.autograd.grad(system.terminal_value(state, torch.tensor(params)).sum(), state)
    return gradient.numpy()


def relative_error(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Per-point ‖actual − expected‖ / ‖expected‖."""
    return np.linalg.norm(actual - expected, axis=1) / np.maximum(np.linalg.norm(expected, axis=1), 1e-12)


def near_kink(system, network: NumpyValueNetwork, states, params) -> np.ndarray:
    """Points within about one finite-difference step of a kink of V(·, 0), where the finite-difference
    gradient is a two-sided average."""
    _, fd = network.target_and_gradient(states, params)
    exact = target_gradient_autograd(system, states, params)
    return relative_error(fd, exact) > 1e-6


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_matches_the_float32_torch_model(model, dtype):
    vf, _ = model
    network = NumpyValueNetwork.from_network(vf.network, dtype=dtype)
    states, tau, params = sample(vf, POINTS, seed=1)
    value, gradient = network.value_and_gradient(states, tau, params)
    expected_value, expected_gradient = torch_value_and_gradient(vf.network, states, tau, params, torch.float32)
    assert value.dtype == gradient.dtype == np.float64
    assert value.shape == (POINTS,) and gradient.shape == (POINTS, vf.system.state_dim)
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-5)
    kinks = near_kink(vf.system, network, states, params)
    errors = relative_error(gradient, expected_gradient)
    differ = int(np.sum(errors > 1e-4))
    # a random point lies within one step (1e-6 of the range) of a kink with probability ~1e-6
    assert kinks.sum() <= POINTS // 100, f"{kinks.sum()} of {POINTS} points near a kink of l"
    assert np.all(errors[~kinks] <= 1e-4), f"{differ} of {POINTS} gradients differ by > 1e-4, max {errors.max():.2e}"


def test_float64_matches_a_float64_torch_copy_tightly(model):
    """Same arithmetic in the same precision: only rounding and the finite-difference ∇l remain."""
    vf, network = model
    states, tau, params = sample(vf, POINTS, seed=2)
    value, gradient = network.value_and_gradient(states, tau, params)
    expected_value, expected_gradient = torch_value_and_gradient(vf.network, states, tau, params, torch.float64)
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-12)
    kinks = near_kink(vf.system, network, states, params)
    assert np.all(relative_error(gradient, expected_gradient)[~kinks] <= 1e-7)


@pytest.mark.parametrize("fraction", [0.0, 0.4, 1.0])
def test_matches_value_function_at_a_common_horizon(model, fraction):
    """The public torch path (input checks, float32) with one τ for the batch, τ = 0 included (V = l)."""
    vf, network = model
    states, _, params = sample(vf, 64, seed=3)
    horizon = fraction * vf.horizon
    expected_value, expected_gradient = vf.value_and_gradient(states, params, horizon=horizon)
    value, gradient = network.value_and_gradient(states, horizon, params)
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-5)
    np.testing.assert_allclose(vf.value(states, params, horizon=horizon), value, rtol=0, atol=1e-5)
    kinks = near_kink(vf.system, network, states, params)
    assert np.all(relative_error(gradient, expected_gradient)[~kinks] <= 1e-4)
    if fraction == 0.0:
        np.testing.assert_array_equal(value, vf.system.terminal_value(states, params))  # l, or max(l, g)


def test_value_is_the_value_of_value_and_gradient(model):
    vf, network = model
    states, tau, params = sample(vf, 33, seed=4)
    np.testing.assert_allclose(network.value(states, tau, params), network.value_and_gradient(states, tau, params)[0])


def test_a_gradient_after_a_value_of_the_same_batch_is_the_fresh_gradient_bit_for_bit(model):
    """The value pass is kept for a gradient query of the same inputs (its forward half): the answer
    is the same bits as a fresh query's, and other inputs never get another batch's pass."""
    vf, network = model
    states, tau, params = sample(vf, 2 * MEMO_ROWS, seed=11)
    fresh = NumpyValueNetwork.from_network(vf.network)
    expected = fresh.value_and_gradient(states, tau, params)
    network.value(states, tau, params)
    for _ in range(MEMO_ENTRIES - 1):  # later passes of other batches (a filter's successors) keep it
        network.value(*sample(vf, MEMO_ROWS, seed=12))
    reused = network.value_and_gradient(states, tau, params)
    assert all(len(entry[0][0]) == MEMO_ROWS for entry in network._memo_entries())  # used once, then gone
    for got, want in zip(reused, expected, strict=True):
        np.testing.assert_array_equal(got, want)
    # one input bit changed: the kept pass is not used, the answer is that batch's own
    network.value(states, tau, params)
    moved = states.copy()
    moved[5, 0] = np.nextafter(moved[5, 0], np.inf)
    for got, want in zip(
        network.value_and_gradient(moved, tau, params), fresh.value_and_gradient(moved, tau, params), strict=True
    ):
        np.testing.assert_array_equal(got, want)
    # β of one row changed likewise
    network.value(states, tau, params)
    other = params.copy()
    other[0] = vf.system.beta_low
    for got, want in zip(
        network.value_and_gradient(states, tau, other), fresh.value_and_gradient(states, tau, other), strict=True
    ):
        np.testing.assert_array_equal(got, want)


def test_single_state_scalar_tau_one_param_row_and_float32_input(model):
    vf, network = model
    states, tau, params = sample(vf, 1, seed=5)
    states = states.astype(np.float32)
    batch = network.value_and_gradient(
        np.repeat(states, 3, axis=0).astype(np.float64), np.repeat(tau, 3), np.repeat(params, 3, axis=0)
    )
    value, gradient = network.value_and_gradient(states, tau[0], params[0])
    assert value.shape == (1,) and gradient.shape == (1, vf.system.state_dim)
    assert value.dtype == gradient.dtype == np.float64
    np.testing.assert_allclose(value, batch[0][:1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(gradient, batch[1][:1], rtol=1e-12, atol=1e-12)


def test_uses_the_systems_target_gradient_when_it_has_one(monkeypatch):
    vf = load_value_function("air3d")
    calls = []

    def target_gradient(state, params):
        calls.append(state.shape)
        radius = np.sqrt(state[:, 0] ** 2 + state[:, 1] ** 2)
        return np.stack([state[:, 0] / radius, state[:, 1] / radius, np.zeros_like(radius)], axis=1)

    states, tau, params = sample(vf, 16, seed=6)
    finite_difference = NumpyValueNetwork.from_network(vf.network).value_and_gradient(states, tau, params)
    monkeypatch.setattr(vf.system, "target_gradient", target_gradient, raising=False)
    analytic = NumpyValueNetwork.from_network(vf.network).value_and_gradient(states, tau, params)
    assert calls == [(16, 3)]
    np.testing.assert_allclose(analytic[0], finite_difference[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(analytic[1], finite_difference[1], rtol=0, atol=1e-8)


def test_queries_hold_numpy_blas_at_one_thread_and_restore_it(monkeypatch):
    limit = numpy_blas_limit()
    if not isinstance(limit, BlasThreadLimit):
        pytest.skip("numpy does not use OpenBLAS here")
    vf = load_value_function("air3d")
    seen = []
    monkeypatch.setattr(
        vf.system, "target_gradient", lambda state, params: seen.append(limit._get()) or 0.0, raising=False
    )
    states, tau, params = sample(vf, 64, seed=8)
    before = limit._get()
    limited = NumpyValueNetwork.from_network(vf.network).value_and_gradient(states, tau, params)
    free = NumpyValueNetwork.from_network(vf.network, single_thread_blas=False).value_and_gradient(states, tau, params)
    assert seen == [1, before] and limit._get() == before
    np.testing.assert_allclose(limited[0], free[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(limited[1], free[1], rtol=0, atol=1e-12)


def test_finite_difference_at_a_kink_blends_the_two_sides():
    """Rocket: l = max(|y − p| − 20, z − 20) / 150 outside the pad, a kink where the branches tie.

    Within one step h of the kink the central difference mixes the slopes (s, 0) and (0, s) of
    the two branches, where autograd takes the active branch's; on the tie itself both give the
    average (torch splits the gradient of a tied maximum). Only such points differ.
    """
    vf = load_value_function("rocket_landing")
    network = NumpyValueNetwork.from_network(vf.network)
    scale = vf.system.outside_scale
    step_y, step_z = 1e-6 * (vf.system.state_high[:2] - vf.system.state_low[:2])
    params = np.zeros((2, 1))
    offset = 0.3 * step_z
    states = np.array([[60.0, 60.0, 0.3, 5.0, -5.0, 0.0], [60.0, 60.0 + offset, 0.3, 5.0, -5.0, 0.0]])
    _, gradient = network.target_and_gradient(states, params)
    exact = target_gradient_autograd(vf.system, states, params)
    np.testing.assert_allclose(gradient[0, :2], [scale / 2, scale / 2], rtol=1e-6)
    np.testing.assert_allclose(exact[0, :2], [scale / 2, scale / 2], rtol=1e-12)
    # on the z branch, δ = 0.3 h_z from the tie: fd = ((h_y − δ) / 2h_y, (h_z + δ) / 2h_z) · s, autograd (0, s)
    blend = [(step_y - offset) / (2 * step_y), (step_z + offset) / (2 * step_z)]
    np.testing.assert_allclose(gradient[1, :2], np.array(blend) * scale, rtol=1e-6)
    np.testing.assert_allclose(exact[1, :2], [0.0, scale], rtol=1e-12)
    assert near_kink(vf.system, network, states, params).tolist() == [False, True]
    np.testing.assert_array_equal(gradient[:, 2:], 0.0)


def _run(script: str, timeout: float = 60) -> subprocess.CompletedProcess:
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)],
        cwd=ROOT,
        env=environment,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_query_path_never_imports_torch(tmp_path):
    """Import the numpy network, and the modules it imports, from bare ``filters`` and
    ``filters.model`` packages (their ``__init__`` files, which import torch, are not run), query
    it on a small batch and on one large enough for the chunk threads and the BLAS limit, and
    check that torch was never imported."""
    package = ROOT / "filters"
    vf = load_value_function("three_vehicle")
    network = NumpyValueNetwork.from_network(vf.network)
    states, tau, params = sample(vf, 8, seed=7)
    expected = network.value_and_gradient(states, tau, params)
    big_states, big_tau, big_params = sample(vf, 3 * GRADIENT_CHUNK + 5, seed=8)
    big_expected = network.value_and_gradient(big_states, big_tau, big_params)
    assert network.terminal is not None  # the shipped model is time-marched: its terminal's copy is queried too
    arrays = {"terminal_horizon": np.array(network.terminal_horizon)}
    for prefix, part in (("", network), ("terminal_", network.terminal)):
        arrays |= {f"{prefix}first_weight": part.first_weight, f"{prefix}first_bias": part.first_bias}
        arrays |= {f"{prefix}hidden_weight_{i}": w for i, w in enumerate(part.hidden_weights)}
        arrays |= {f"{prefix}hidden_bias_{i}": b for i, b in enumerate(part.hidden_biases)}
        arrays |= {f"{prefix}output_weight": part.output_weight, f"{prefix}output_bias": np.array(part.output_bias)}
    arrays |= {"states": states, "tau": tau, "params": params, "value": expected[0], "gradient": expected[1]}
    arrays |= {"big_states": big_states, "big_tau": big_tau, "big_params": big_params}
    arrays |= {"big_value": big_expected[0], "big_gradient": big_expected[1]}
    np.savez(tmp_path / "model.npz", **arrays)
    result = _run(
        f"""
        import dataclasses, importlib, sys, types
        import numpy as np
        from safe_envs import get_system
        for name, folder in (("filters", {str(package)!r}), ("filters.model", {str(package / "model")!r})):
            sys.modules[name] = types.ModuleType(name)
            sys.modules[name].__path__ = [folder]
        module = importlib.import_module("filters.model.numpy_network")
        siblings = ("blas_threads", "chunk_pool", "forward_memo", "numpy_chunks", "numpy_folding", "target_gradient")
        assert {{f"filters.model.{{name}}" for name in siblings}} <= set(sys.modules)
        data = np.load({str(tmp_path / "model.npz")!r})
        layers = sum(name.startswith("hidden_weight_") for name in data.files)

        def rebuilt(system, prefix, **marching):
            return module.NumpyValueNetwork(
                system, data[prefix + "first_weight"], data[prefix + "first_bias"],
                [data[f"{{prefix}}hidden_weight_{{i}}"] for i in range(layers)],
                [data[f"{{prefix}}hidden_bias_{{i}}"] for i in range(layers)],
                data[prefix + "output_weight"], float(data[prefix + "output_bias"]), **marching,
            )

        system = get_system("three_vehicle")
        horizon = float(data["terminal_horizon"])
        terminal = rebuilt(dataclasses.replace(system, tube_horizon=horizon), "terminal_")
        network = rebuilt(system, "", terminal=terminal, terminal_horizon=horizon)
        value, gradient = network.value_and_gradient(data["states"], data["tau"], data["params"])
        assert np.array_equal(value, data["value"]) and np.array_equal(gradient, data["gradient"])
        value, gradient = network.value_and_gradient(data["big_states"], data["big_tau"], data["big_params"])
        assert np.array_equal(value, data["big_value"]) and np.array_equal(gradient, data["big_gradient"])
        assert "torch" not in sys.modules, "torch was imported"
        print("ok")
        """
    )
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


def test_forked_child_queries_after_the_parent_used_torch_threads():
    """gymnasium's async vector envs fork; the numpy path must work in a child of a torch-threaded parent.

    The child arms an alarm, so a deadlock kills it (and fails the test) instead of leaving an
    orphan; the outer timeout guards the parent.
    """
    result = _run(
        """
        import os, signal, sys
        import numpy as np
        import torch
        from filters import load_value_function
        from filters.model.numpy_network import NumpyValueNetwork

        vf = load_value_function("air3d")
        network = NumpyValueNetwork.from_network(vf.network)
        system, rng = vf.system, np.random.default_rng(0)
        big = rng.uniform(system.state_low, system.state_high, (8192, 3))
        torch.set_num_threads(2)
        vf.network.value_and_state_gradient(*vf._tensors(big, 1.0, np.ones((8192, 1))))  # torch's intra-op pool
        free = NumpyValueNetwork.from_network(vf.network, single_thread_blas=False)
        free.value_and_gradient(big[:512], np.full(512, 0.5), np.ones((512, 1)))  # numpy's BLAS threads
        expected_big = network.value_and_gradient(big, np.full(8192, 0.5), np.ones((8192, 1)))  # chunk threads
        states, tau, params = big[:4], np.full(4, 0.5), np.zeros((4, 1))
        expected = network.value_and_gradient(states, tau, params)
        pid = os.fork()
        if pid == 0:
            signal.alarm(20)
            try:
                value, gradient = network.value_and_gradient(states, tau, params)
                ok = np.array_equal(value, expected[0]) and np.array_equal(gradient, expected[1])
                value, gradient = network.value_and_gradient(big, np.full(8192, 0.5), np.ones((8192, 1)))
                ok = ok and np.array_equal(value, expected_big[0]) and np.array_equal(gradient, expected_big[1])
                os._exit(0 if ok else 3)
            except BaseException:
                os._exit(4)
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
        print("child exit", code)
        sys.exit(0 if code == 0 else 1)
        """
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("chunk", [97, 2048])
def test_hand_written_gradient_pass_equals_autograd(model, chunk):
    """The batched inference pass (hand backpropagation, reused buffers, chunks that do not divide
    N) gives autograd's V and ∂V/∂x through the same network, in float64 to 1e-10."""
    vf, _ = model
    states, tau, params = sample(vf, 500, seed=7)
    expected_value, expected_gradient = torch_value_and_gradient(vf.network, states, tau, params, torch.float64)
    network = copy.deepcopy(vf.network).double()
    with torch.inference_mode():  # a user's context must not break the target's autograd
        value, gradient = network.value_and_state_gradient(
            torch.tensor(states), torch.tensor(tau), torch.tensor(params), chunk=chunk
        )
    np.testing.assert_allclose(value.numpy(), expected_value, rtol=0, atol=1e-10)
    assert relative_error(gradient.numpy(), expected_gradient).max() < 1e-10


def test_batched_value_and_gradient_matches_float64_autograd(model):
    """ValueFunction.value_and_gradient on a large batch (the float32 torch path) agrees with float64
    autograd to float32 accuracy."""
    vf, _ = model
    states, _, params = sample(vf, 5000, seed=8)
    value, gradient = vf.value_and_gradient(states, params)
    tau = np.full(len(states), vf.horizon)
    expected_value, expected_gradient = torch_value_and_gradient(
        vf.network, vf.system.wrap_state(states), tau, params, torch.float64
    )
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-4)
    assert np.quantile(relative_error(gradient, expected_gradient), 0.99) < 1e-3


@pytest.mark.parametrize("scenario", ["air3d", "human_robot"])
def test_gradient_is_finite_at_the_apex_of_a_distance_target(scenario):
    """l = ‖p‖ − r has no derivative at p = 0; autograd of a plain sqrt gives NaN there, which
    the batched path would hand to the filter."""
    vf = load_value_function(scenario)
    system = vf.system
    states = np.zeros((64, system.state_dim))
    params = np.tile(np.asarray(system.nominal_beta, float), (64, 1))
    if scenario == "human_robot":
        states[:, :2] = params[:, :2]
    _, gradient = vf.value_and_gradient(states, params)
    assert np.isfinite(gradient).all()


def test_a_network_reading_the_systems_features_of_beta_round_trips(tmp_path):
    """param_encoding="system": the human's belief enters as the arc half-width w(b). The numpy copy,
    the hand-written batched pass and a saved-and-loaded model agree with autograd; the encoded
    feature stays in [−1, 1] over the whole belief range; the default reads β as given."""
    from filters.model.file_format import save_model
    from filters.model.network import ValueNetwork
    from safe_envs import get_system

    system = get_system("human_robot")
    torch.manual_seed(0)
    network = ValueNetwork(system, hidden_width=32, hidden_layers=2, param_encoding="system")
    rng = np.random.default_rng(0)
    states = rng.uniform(-2, 2, (300, 2))
    params = np.c_[rng.uniform(-2, 2, (300, 2)), rng.uniform(0, 1, 300)]
    tau = rng.uniform(0, system.horizon, 300)
    expected_value, expected_gradient = torch_value_and_gradient(network, states, tau, params, torch.float64)
    value, gradient = NumpyValueNetwork.from_network(network).value_and_gradient(states, tau, params)
    np.testing.assert_allclose(value, expected_value, atol=1e-9)
    assert relative_error(gradient, expected_gradient).max() < 1e-8
    features = network.encode(torch.zeros(300, 2), torch.zeros(300), torch.tensor(params, dtype=torch.float32))
    assert features[:, -1].abs().max() <= 1 + 1e-6 and features[:, -1].std() > 0.3
    save_model(tmp_path / "model", network, {"scenario": "human_robot", "system": system.describe()})
    loaded = load_value_function(tmp_path / "model")
    assert loaded.network.param_encoding == "system"
    big = np.c_[rng.uniform(-2, 2, (600, 2))]
    big_params = np.tile([0.0, 0.0, 0.9], (600, 1))
    expected, _ = torch_value_and_gradient(network, big, np.full(600, system.horizon), big_params, torch.float64)
    np.testing.assert_allclose(loaded.value(big, big_params), expected, atol=1e-5)
    assert ValueNetwork(system, hidden_width=8, hidden_layers=1).param_encoding == "raw"


@pytest.mark.parametrize("layers", [1, 2, 4])
def test_hand_written_gradient_pass_holds_for_any_depth(layers):
    """The output weight is folded into the last layer's backward product: exact for every depth."""
    from filters.model.network import ValueNetwork
    from safe_envs.scenarios import get_system

    network = ValueNetwork(get_system("air3d"), 32, layers).double()
    generator = torch.Generator().manual_seed(layers)
    states = torch.rand(300, 3, generator=generator, dtype=torch.float64) * 2 - 1
    tau = torch.rand(300, generator=generator, dtype=torch.float64)
    params = torch.rand(300, 1, generator=generator, dtype=torch.float64) * 3 - 1.5
    leaf = states.clone().requires_grad_(True)
    expected = network(leaf, tau, params)
    (expected_gradient,) = torch.autograd.grad(expected.sum(), leaf)
    value, gradient = network.value_and_state_gradient(states, tau, params, chunk=97)
    torch.testing.assert_close(value, expected.detach(), rtol=0, atol=1e-12)
    torch.testing.assert_close(gradient, expected_gradient, rtol=0, atol=1e-12)


def test_a_network_reading_more_beta_features_than_beta_has(tmp_path):
    """The human's "system_backward_reach" encoding reads the arc width w and max(0, −cos w), four
    features for three parameters: the network sizes its input from them, and the numpy copy
    (which folds a relative-input network itself), the hand-written batched pass and autograd
    agree. An encoding the system does not name is refused by name."""
    from filters.model.network import ValueNetwork
    from safe_envs.systems.human_robot import HumanFRT

    system = HumanFRT()
    assert system.network_param_bounds_for("system_backward_reach")[3] == pytest.approx((0.0, 0.9849), abs=1e-4)
    with pytest.raises(ValueError, match="param_encoding must be one of"):
        ValueNetwork(system, 8, 1, param_encoding="system_kink")
    torch.manual_seed(0)
    network = ValueNetwork(system, 32, 2, param_encoding="system_backward_reach", relative_inputs=True).double()
    assert network.input_dim == 2 + 1 + 4
    rng = np.random.default_rng(3)
    states = rng.uniform(-2, 2, (300, 2))
    tau = rng.uniform(0, system.horizon, 300)
    params = np.column_stack([rng.uniform(-2, 2, (300, 2)), rng.uniform(0, 1, 300)])
    expected_value, expected_gradient = torch_value_and_gradient(network, states, tau, params, torch.float64)
    fast = NumpyValueNetwork.from_network(network)
    value, gradient = fast.value_and_gradient(states, tau, params)
    # the fold's map is stored in float32: ~1e-9 off, where an unfolded read would be off by ~1e-2
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-7)
    np.testing.assert_allclose(gradient, expected_gradient, rtol=0, atol=1e-6)
    batched_value, batched_gradient = network.value_and_state_gradient(
        torch.tensor(states), torch.tensor(tau), torch.tensor(params), chunk=97
    )
    np.testing.assert_allclose(batched_value.numpy(), expected_value, rtol=0, atol=1e-10)
    np.testing.assert_allclose(batched_gradient.numpy(), expected_gradient, rtol=0, atol=1e-8)
    # saved and loaded, the model reads β the same way (its JSON names the encoding)
    from filters.model.file_format import save_model

    save_model(tmp_path / "model", network.folded().float(), {"scenario": "human_robot", "system": system.describe()})
    loaded = load_value_function(tmp_path / "model")
    assert loaded.network.param_encoding == "system_backward_reach"
    np.testing.assert_allclose(loaded.value(states, params, horizon=1.0), fast.value(states, 1.0, params), atol=1e-5)


def test_the_chunked_pass_over_threads_equals_autograd(model):
    """Batches larger than a chunk run in chunks over threads (biases folded into the matmuls,
    reused buffers, a ragged last chunk): V and ∂V/∂x equal float64 autograd to 1e-10, and V
    alone equals the forward pass."""
    vf, network = model
    count = 2 * GRADIENT_CHUNK + 5
    states, tau, params = sample(vf, count, seed=11)
    expected_value, expected_gradient = torch_value_and_gradient(vf.network, states, tau, params, torch.float64)
    value, gradient = network.value_and_gradient(states, tau, params)
    np.testing.assert_allclose(value, expected_value, rtol=0, atol=1e-10)
    assert relative_error(gradient, expected_gradient).max() < 1e-8
    states, tau, params = sample(vf, VALUE_CHUNK + 7, seed=12)
    expected_value, _ = torch_value_and_gradient(vf.network, states, tau, params, torch.float64)
    np.testing.assert_allclose(network.value(states, tau, params), expected_value, rtol=0, atol=1e-10)


def test_chunks_cover_every_row_once_and_a_failing_chunk_raises_its_error():
    covered = np.zeros(10_001, int)

    def count_rows(begin: int, end: int) -> None:
        covered[begin:end] += 1

    run_in_chunks(len(covered), 1_000, count_rows)
    assert (covered == 1).all()

    def fail_at_the_seventh_chunk(begin: int, end: int) -> None:
        if begin == 6_000:
            raise ValueError("chunk 6000 failed")

    with pytest.raises(ValueError, match="chunk 6000 failed"):
        run_in_chunks(len(covered), 1_000, fail_at_the_seventh_chunk)


def test_concurrent_large_queries_from_several_threads_agree_with_one_serial_query():
    """Each thread has its own chunk buffers: four user threads querying at once get exactly the
    serial answers."""
    from concurrent.futures import ThreadPoolExecutor

    vf = load_value_function("air3d")
    network = vf.numpy_network
    batches = [sample(vf, 3 * GRADIENT_CHUNK + 1, seed=20 + k) for k in range(4)]
    serial = [network.value_and_gradient(*batch) for batch in batches]
    with ThreadPoolExecutor(4) as users:
        concurrent = list(users.map(lambda batch: network.value_and_gradient(*batch), batches))
    for (value, gradient), (expected_value, expected_gradient) in zip(concurrent, serial, strict=True):
        assert np.array_equal(value, expected_value) and np.array_equal(gradient, expected_gradient)


def test_the_chunk_threads_respect_omp_num_threads(monkeypatch):
    """A user who sets OMP_NUM_THREADS=1 gets every chunk in the calling thread."""
    import threading

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert worker_count() == 1
    threads = set()
    run_in_chunks(10_000, 1_000, lambda begin, end: threads.add(threading.get_ident()))
    assert threads == {threading.get_ident()}
    monkeypatch.setenv("OMP_NUM_THREADS", "not a number")
    assert worker_count() == len(os.sched_getaffinity(0))
