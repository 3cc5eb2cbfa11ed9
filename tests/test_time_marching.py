"""Time-marching: a model that continues a terminal model V1 past its horizon T1.

V(x, τ) = V1(x, min(τ, T1)) + (max(τ − T1, 0) / (T − T1)) · s · NN, so V(x, T1) = V1(x, T1) by
construction; the model file records V1 by path and hash, and loading refuses another V1.
Most checks run on a 1-D scenario defined here whose value is known in closed form.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from array_api_compat import array_namespace

import safe_envs
from filters.model.file_format import (
    METADATA_FILE,
    TerminalModelMismatch,
    load_terminal,
    save_model,
)
from filters.model.network import ValueNetwork
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.value_function import load_value_function
from filters.training import TrainConfig, Trainer, export_model
from safe_envs.scenarios import get_system
from safe_envs.systems import Box, ControlAffineSystem
from safe_envs.systems.base import constant_bound

torch.set_num_threads(1)

DRIFT, PUSH = 0.5, 0.25  # ẋ = −DRIFT + PUSH·u, |u| ≤ 1: the state closes on the target at DRIFT − PUSH
CLOSING = DRIFT - PUSH
T1, T = 0.5, 1.0


@dataclass(eq=False)
class DriftLine(ControlAffineSystem):
    """A point drifting towards the half-line x ≤ β at a net DRIFT − PUSH whatever it does:
    V(x, τ; β) = x − β − (DRIFT − PUSH) τ exactly (linear, so a tiny network can hold it)."""

    name = "drift_line"
    state_names = ("x",)
    beta_names = ("offset",)
    control_names = ("push",)
    state_bounds = ((-1.0, 1.0),)
    beta_bounds = ((-0.2, 0.2),)
    nominal_beta = (0.0,)
    problem = "avoid"

    horizon_s: float = T

    def __post_init__(self) -> None:
        self.horizon = float(self.horizon_s)
        self.control_set = Box(low=constant_bound(-1.0), high=constant_bound(1.0), dim=1)

    def drift(self, state, params):
        return state * 0 - DRIFT

    def control_matrix(self, state, params):
        xp = array_namespace(state)
        return xp.ones_like(state)[..., None] * PUSH

    def target(self, state, params):
        return state[..., 0] - params[..., 0]


def true_value(state: np.ndarray, tau: float, params: np.ndarray) -> np.ndarray:
    return state[:, 0] - params[:, 0] - CLOSING * tau


SPEC = safe_envs.ScenarioSpec(
    name="drift_line",
    system=DriftLine,
    env_id="DriftLine-v0",
    entry_point="builtins:object",  # never made: the tests use the system alone
    task_policy=lambda envs, observations: np.zeros((len(observations), 1)),
)


@pytest.fixture(scope="module")
def scenario():
    spec = safe_envs.register_scenario(SPEC)
    yield spec
    safe_envs.unregister_scenario(spec.name)


def exact_terminal(system: ControlAffineSystem) -> ValueNetwork:
    """V1 = x − β − CLOSING τ exactly: a zero output weight, and the bias that makes the correction right."""
    network = ValueNetwork(system, hidden_width=16, hidden_layers=2)
    with torch.no_grad():
        network.output.weight.zero_()
        network.output.bias.fill_(-CLOSING * system.horizon / network.value_scale)
    return network


@pytest.fixture(scope="module")
def terminal_dir(scenario, tmp_path_factory):
    """The exact V1 on [0, T1] as a model folder."""
    system = dataclasses.replace(get_system("drift_line"), horizon_s=T1)
    folder = tmp_path_factory.mktemp("marching") / "terminal"
    save_model(folder, exact_terminal(system), {"scenario": "drift_line", "system": system.describe()})
    return folder


def samples(count: int, system: ControlAffineSystem, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    return states, params


def marched_three_vehicle() -> ValueNetwork:
    """A random 2 s three-vehicle network after a random 1 s one (periodic states, 9-D)."""
    torch.manual_seed(3)
    system = get_system("three_vehicle")  # 2 s
    terminal = ValueNetwork(dataclasses.replace(system, tube_horizon=1.0), hidden_width=24, hidden_layers=2)
    return ValueNetwork(system, hidden_width=24, hidden_layers=2, terminal=terminal)


def test_the_boundary_condition_holds_exactly_and_v1_answers_up_to_its_horizon():
    network = marched_three_vehicle()
    states, params = (torch.as_tensor(a, dtype=torch.float32) for a in samples(500, network.system))
    with torch.no_grad():
        for tau in (0.0, 0.3, 1.0):
            times = torch.full((500,), tau)
            # bit for bit: the correction's weight is 0 up to T1
            torch.testing.assert_close(
                network(states, times, params), network.terminal(states, times, params), rtol=0, atol=0
            )
        beyond = network(states, torch.full((500,), 1.5), params)
        assert (beyond - network.terminal(states, torch.full((500,), 1.0), params)).abs().max() > 1e-3
        # continuity at the seam: V(T1 + ε) → V1(T1)
        seam = network.terminal(states, torch.full((500,), 1.0), params)
        gaps = [
            (network(states, torch.full((500,), 1.0 + eps), params) - seam).abs().max() for eps in (1e-2, 1e-3, 1e-4)
        ]
        assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-3
    # only V2's weights are the network's (V1 is frozen and not saved with it)
    assert not any(name.startswith("terminal") for name in network.state_dict())
    assert not any(p.requires_grad for p in network.terminal.parameters())


def test_the_frozen_terminal_gives_the_loss_the_same_residual_and_weight_gradient_as_full_autograd():
    from filters.training import hji_residual

    network = marched_three_vehicle()
    states, params = (torch.as_tensor(a, dtype=torch.float32) for a in samples(200, network.system, seed=1))
    tau = torch.rand(200) + 1.0
    fast, _ = hji_residual(network, states.clone(), tau.clone(), params)  # every τ beyond T1: the frozen path
    fast_gradient = torch.autograd.grad(fast.abs().mean(), list(network.parameters()))
    # one extra row below the seam sends the batch through autograd of V1 itself
    full, _ = hji_residual(
        network,
        torch.cat([states, states[:1]]),
        torch.cat([tau, tau.new_tensor([0.5])]),
        torch.cat([params, params[:1]]),
    )
    full_gradient = torch.autograd.grad(full[:-1].abs().mean(), list(network.parameters()))
    torch.testing.assert_close(fast, full[:-1], rtol=0, atol=1e-5)
    for a, b in zip(fast_gradient, full_gradient, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("count", [7, 5_000])  # the small-batch pass and the chunks over threads
def test_the_numpy_path_equals_the_torch_path(count):
    network = marched_three_vehicle().double()
    states, params = samples(count, network.system, seed=2)
    tau = np.random.default_rng(4).uniform(0.0, 2.0, count)  # both sides of the seam
    tau[:3] = (0.0, 1.0, 2.0)
    copy = NumpyValueNetwork.from_network(network)
    torch_inputs = [torch.as_tensor(a) for a in (states, tau, params)]
    with torch.no_grad():
        expected = network(*torch_inputs).numpy()
    value = copy.value(states, tau, params)
    np.testing.assert_allclose(value, expected, rtol=0, atol=1e-10)
    value_again, gradient = copy.value_and_gradient(states, tau, params)
    np.testing.assert_allclose(value_again, expected, rtol=0, atol=1e-10)
    expected_value, expected_gradient = network.value_and_state_gradient(*torch_inputs)
    np.testing.assert_allclose(value_again, expected_value.numpy(), rtol=0, atol=1e-10)
    # ∇l of three_vehicle's min over pairs: the numpy copy's central differences agree away from kinks
    np.testing.assert_allclose(gradient, expected_gradient.numpy(), rtol=0, atol=1e-5)
    single = NumpyValueNetwork.from_network(network.float(), dtype=np.float32)
    np.testing.assert_allclose(single.value(states, tau, params), expected, rtol=0, atol=2e-5)


def test_a_model_with_another_terminal_than_it_records_is_refused(scenario, terminal_dir, tmp_path):
    system = get_system("drift_line")
    network = ValueNetwork(system, hidden_width=8, hidden_layers=1, terminal=load_terminal(terminal_dir, system))
    save_model(tmp_path / "marched", network, {"scenario": "drift_line", "system": system.describe()})
    entry = json.loads((tmp_path / "marched" / METADATA_FILE).read_text())["network"]["terminal_model"]
    assert entry["path"] == os.path.relpath(terminal_dir, tmp_path / "marched")  # relative: the pair moves together
    assert entry["horizon"] == T1
    load_value_function(tmp_path / "marched")  # as written: loads
    # the terminal retrained (other weights): the marched model continues another V1
    other_terminal = tmp_path / "other"
    small = dataclasses.replace(system, horizon_s=T1)
    save_model(
        other_terminal,
        ValueNetwork(small, hidden_width=16, hidden_layers=2),
        {"scenario": "drift_line", "system": small.describe()},
    )
    metadata = json.loads((tmp_path / "marched" / METADATA_FILE).read_text())
    metadata["network"]["terminal_model"]["path"] = "../other"
    (tmp_path / "marched" / METADATA_FILE).write_text(json.dumps(metadata))
    with pytest.raises(TerminalModelMismatch, match="SHA-256"):
        load_value_function(tmp_path / "marched")
    # an unknown key in the record is refused by name, as in the rest of the network section
    metadata["network"]["terminal_model"] = {**entry, "horizonn": 0.5}
    (tmp_path / "marched" / METADATA_FILE).write_text(json.dumps(metadata))
    with pytest.raises(ValueError, match="horizonn"):
        load_value_function(tmp_path / "marched")


def test_a_terminal_of_other_dynamics_or_no_shorter_horizon_is_refused(scenario, tmp_path):
    system = get_system("drift_line")
    same = tmp_path / "same_horizon"
    save_model(same, ValueNetwork(system, 8, 1), {"scenario": "drift_line", "system": system.describe()})
    with pytest.raises(ValueError, match="strictly between"):
        ValueNetwork(system, 8, 1, terminal=load_terminal(same, system))
    three = get_system("three_vehicle")
    faster = dataclasses.replace(three, speed=0.7, tube_horizon=1.0)
    save_model(
        tmp_path / "faster", ValueNetwork(faster, 8, 1), {"scenario": "three_vehicle", "system": faster.describe()}
    )
    with pytest.raises(TerminalModelMismatch, match="speed"):
        load_terminal(tmp_path / "faster", three)


def test_a_marched_run_learns_the_closed_form_value_beyond_the_terminal_and_resumes(scenario, terminal_dir, tmp_path):
    """Train V2 on [T1, T] after the exact V1 on [0, T1]; V at T must match x − β − CLOSING·T far
    better than V1(x, T1) (what a model without marching would answer at its own horizon)."""
    config = TrainConfig(
        "drift_line",
        terminal_model=str(terminal_dir),
        hidden_width=16,
        hidden_layers=2,
        steps=300,
        batch_size=256,
        learning_rate=1e-3,
        checkpoint_minutes=60,
        log_every=25,
    )
    trainer = Trainer(config, tmp_path / "run")
    assert trainer.network.terminal_horizon == T1
    state, tau, params = trainer.sample_batch(config.steps)
    assert float(tau.min()) >= T1 and float(tau.max()) <= T  # no sample where V1 answers
    losses = [trainer.train_step() for _ in range(100)]
    trainer.save_checkpoint()
    resumed = Trainer(config, tmp_path / "run")
    resumed.load_checkpoint()
    assert resumed.step == 100
    summary = resumed.train(progress=False)
    rows = (tmp_path / "run" / "losses.csv").read_text().splitlines()[1:]
    final = float(rows[-1].split(",")[1])
    assert final < 0.25 * np.mean(losses[:10])
    model = export_model(resumed, tmp_path / "model", summary)
    loaded = load_value_function(model)
    assert loaded.horizon == T and loaded.terminal_horizon == T1
    states, params = samples(400, loaded.system, seed=5)
    ours = loaded.value(states, params)  # at the model's horizon T = T1 + T2
    error = np.abs(ours - true_value(states, T, params)).mean()
    crude = np.abs(true_value(states, T1, params) - true_value(states, T, params)).mean()  # CLOSING·(T − T1)
    assert error < 0.2 * crude
    # up to T1 the model answers by V1 (exact here)
    np.testing.assert_allclose(loaded.value(states, params, horizon=0.3), true_value(states, 0.3, params), atol=1e-5)
    print(f"mean |V - V*| at T: {error:.2e}, against {crude:.4f} for V1(x, T1)")


def test_resuming_after_the_terminal_model_changed_is_refused(scenario, terminal_dir, tmp_path):
    terminal = tmp_path / "terminal"
    shutil.copytree(terminal_dir, terminal)
    config = TrainConfig(
        "drift_line", terminal_model=str(terminal), hidden_width=8, hidden_layers=1, steps=5, batch_size=64
    )
    Trainer(config, tmp_path / "run").train(progress=False)
    small = dataclasses.replace(get_system("drift_line"), horizon_s=T1)
    save_model(terminal, ValueNetwork(small, 16, 2), {"scenario": "drift_line", "system": small.describe()})
    with pytest.raises(ValueError, match="retrained or replaced"):
        Trainer(config, tmp_path / "run").load_checkpoint()


def test_a_run_resumes_where_its_terminal_model_moved_and_only_if_its_weights_are_the_same(
    scenario, terminal_dir, tmp_path
):
    """The checkpoint holds the terminal model by SHA-256: the same files in another folder (as a
    shipped terminal moved into its marched model's folder) resume the run, from the trainer and
    from ``--resume --terminal-model``; other weights there do not."""
    from filters.training import main

    old_place, new_place = tmp_path / "terminal", tmp_path / "shipped" / "terminal"
    shutil.copytree(terminal_dir, old_place)
    config = TrainConfig(
        "drift_line", terminal_model=str(old_place), hidden_width=8, hidden_layers=1, steps=10, batch_size=64
    )
    first = Trainer(config, tmp_path / "run")
    for _ in range(4):
        first.train_step()
    first.save_checkpoint()
    shutil.copytree(old_place, new_place)
    shutil.rmtree(old_place)
    moved = Trainer(dataclasses.replace(config, terminal_model=str(new_place)), tmp_path / "run")
    moved.load_checkpoint()
    assert moved.step == 4
    assert main(["drift_line", "--resume", "--run-dir", str(tmp_path / "run"), "--terminal-model", str(new_place)]) == 0
    record = json.loads((tmp_path / "run" / "model" / METADATA_FILE).read_text())
    assert record["training"]["steps"] == 10
    assert record["training_config"]["terminal_model"] == str(new_place)
    # other weights in the new place: another terminal, refused
    small = dataclasses.replace(get_system("drift_line"), horizon_s=T1)
    save_model(new_place, ValueNetwork(small, 16, 2), {"scenario": "drift_line", "system": small.describe()})
    with pytest.raises(ValueError, match="if it moved"):
        Trainer(
            dataclasses.replace(config, terminal_model=str(new_place), steps=10), tmp_path / "run"
        ).load_checkpoint()


def test_a_marched_model_continues_on_another_terminal_of_the_same_horizon(scenario, terminal_dir, tmp_path):
    """init_from a marched model with the run's own terminal_model (e.g. the terminal held to
    counterexamples since): the run keeps the model's correction and adds it to its own terminal, so
    V changes by exactly the terminals' difference at T1; the parent records the terminal replaced.
    A terminal of another horizon is refused."""
    common = dict(hidden_width=8, hidden_layers=1, steps=5, batch_size=64, checkpoint_minutes=60)
    first = Trainer(TrainConfig("drift_line", terminal_model=str(terminal_dir), **common), tmp_path / "first")
    model = export_model(first, tmp_path / "model", first.train(progress=False))
    short = dataclasses.replace(get_system("drift_line"), horizon_s=T1)
    moved = exact_terminal(short)
    with torch.no_grad():
        moved.output.bias.add_(0.3 / moved.value_scale)  # V1 + 0.3 at every τ
    save_model(tmp_path / "moved", moved, {"scenario": "drift_line", "system": short.describe()})
    config = TrainConfig("drift_line", terminal_model=str(tmp_path / "moved"), init_from=str(model), **common)
    trainer = Trainer(config, tmp_path / "second")
    parent = trainer.initialise_from_model(model)
    old = json.loads((model / METADATA_FILE).read_text())["network"]["terminal_model"]
    assert parent["terminal_replaced"] == old
    states, params = samples(200, trainer.system, seed=2)
    state, beta = torch.as_tensor(states, dtype=torch.float32), torch.as_tensor(params, dtype=torch.float32)
    tau = torch.full((200,), 0.8)
    reference = load_value_function(model).network
    with torch.no_grad():
        shift = trainer.network(state, tau, beta) - reference(state, tau, beta)
    torch.testing.assert_close(shift, torch.full_like(shift, 0.3), atol=1e-5, rtol=0)
    other = dataclasses.replace(get_system("drift_line"), horizon_s=0.4)
    save_model(tmp_path / "other", exact_terminal(other), {"scenario": "drift_line", "system": other.describe()})
    refused = TrainConfig("drift_line", terminal_model=str(tmp_path / "other"), init_from=str(model), **common)
    with pytest.raises(ValueError, match="differs from the run's in terminal_model"):
        Trainer(refused, tmp_path / "third").initialise_from_model(model)
