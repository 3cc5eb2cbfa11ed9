"""The trainer: resumable with nothing lost, configuration checked, residual correct."""

import csv
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from filters.training import TrainConfig, Trainer, default_config, hji_residual, main
from filters.training.checkpoint import changed_training_fields
from filters.training.settings import unknown_fields

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parent.parent


def small_config(**overrides):
    values = dict(hidden_width=32, hidden_layers=2, steps=40, batch_size=256, checkpoint_minutes=60)
    values.update(overrides)
    return TrainConfig("air3d", **values)


# a tiny run of the CLI: seconds, not the shipped recipe's hour
SMALL_CLI = ["air3d", "--steps", "3", "--batch-size", "64", "--hidden-width", "16", "--hidden-layers", "2"]


def logged_steps(path):
    with open(path, newline="") as handle:
        return [int(row[0]) for row in list(csv.reader(handle))[1:]]


@pytest.mark.parametrize("focus_fraction", [0.0, 0.5])
def test_resume_reproduces_an_uninterrupted_run(tmp_path, focus_fraction):
    straight = Trainer(small_config(focus_fraction=focus_fraction), tmp_path / "straight")
    straight.train(progress=False)

    first = Trainer(small_config(steps=40, focus_fraction=focus_fraction), tmp_path / "resumed")
    for _ in range(15):
        first.train_step()
    first.save_checkpoint()
    del first  # "killed"
    second = Trainer(small_config(focus_fraction=focus_fraction), tmp_path / "resumed")
    second.load_checkpoint()
    assert second.step == 15
    second.train(progress=False)
    for name, tensor in straight.network.state_dict().items():
        torch.testing.assert_close(second.network.state_dict()[name], tensor, rtol=0, atol=0)


def test_cpu_time_adds_up_over_sessions_and_is_unknown_after_an_old_checkpoint(tmp_path, monkeypatch):
    first = Trainer(small_config(steps=20), tmp_path / "run")
    step = first.train_step

    def interrupted_at_ten():
        if first.step == 10:
            raise KeyboardInterrupt  # stopped by hand: the run checkpoints what it has
        return step()

    monkeypatch.setattr(first, "train_step", interrupted_at_ten)
    with pytest.raises(KeyboardInterrupt):
        first.train(progress=False)
    spent = first.cpu_time
    assert spent > 0
    second = Trainer(small_config(steps=20), tmp_path / "run")
    second.load_checkpoint()
    assert second.step == 10 and second.cpu_time == spent  # kept by the checkpoint
    summary = second.train(progress=False)
    # the second session adds its own: compared unrounded, since the summary rounds to 0.1 s and a
    # fast CPU runs these few steps in less (process_time counts in nanoseconds on Linux)
    assert second.cpu_time > spent
    assert summary["cpu_time_s"] == round(second.cpu_time, 1)
    # a checkpoint written before CPU time was kept: the total is not known, and says so
    payload = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    del payload["cpu_time"]
    payload["step"] = 10
    torch.save(payload, tmp_path / "run" / "checkpoint.pt")
    third = Trainer(small_config(steps=20), tmp_path / "run")
    third.load_checkpoint()
    assert third.train(progress=False)["cpu_time_s"] is None


def test_checkpoint_of_another_network_is_refused(tmp_path):
    trainer = Trainer(small_config(), tmp_path)
    trainer.save_checkpoint()
    other = Trainer(small_config(hidden_width=16), tmp_path)
    with pytest.raises(ValueError, match="hidden_width"):
        other.load_checkpoint()
    (tmp_path / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        trainer.load_checkpoint()


def test_no_partial_checkpoint_is_left_behind(tmp_path):
    trainer = Trainer(small_config(), tmp_path)
    trainer.save_checkpoint()
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_curriculum_and_learning_rate_schedule():
    trainer = Trainer(small_config(steps=100, curriculum_fraction=0.5), "unused")
    assert trainer.tau_max(0) == pytest.approx(0.02)
    assert trainer.tau_max(49) == pytest.approx(1.0)
    assert trainer.tau_max(99) == pytest.approx(1.0)
    assert trainer.learning_rate(0) == pytest.approx(trainer.config.learning_rate)
    assert trainer.learning_rate(100) == pytest.approx(trainer.config.final_learning_rate)


def test_warmup_grows_the_learning_rate_linearly_then_decays_it():
    trainer = Trainer(small_config(steps=100, warmup_steps=10), "unused")
    cosine = Trainer(small_config(steps=100), "unused")
    assert trainer.learning_rate(0) == pytest.approx(0.1 * cosine.learning_rate(0))
    assert trainer.learning_rate(4) == pytest.approx(0.5 * cosine.learning_rate(4))
    assert trainer.learning_rate(50) == pytest.approx(cosine.learning_rate(50))


def test_a_run_started_from_a_saved_model_computes_its_value_and_records_it(tmp_path):
    """init_from loads the shipped human model (relative inputs: the fold is undone) so that the
    fresh network gives the saved V; the exported model names its parent, also after a resume."""
    from filters import load_value_function
    from filters.training import export_model

    shipped = REPO / "trained_models" / "human_robot"
    saved = json.loads((shipped / "model.json").read_text())
    width = saved["network"]["hidden_width"]  # grown past the default recipe's (see the next test)
    config = default_config(
        "human_robot", hidden_width=width, steps=4, batch_size=64, checkpoint_minutes=60, init_from=str(shipped)
    )
    trainer = Trainer(config, tmp_path / "run")
    assert trainer.network.relative_inputs
    trainer.initialise_from_model(shipped)
    generator = torch.Generator().manual_seed(5)
    state = torch.rand(300, 2, generator=generator) * 4 - 2
    params = torch.rand(300, 3, generator=generator) * torch.tensor([4.0, 4.0, 1.0]) - torch.tensor([2.0, 2.0, 0.0])
    tau = torch.rand(300, generator=generator) * 1.5
    reference = load_value_function(shipped).network
    with torch.no_grad():
        torch.testing.assert_close(
            trainer.network(state, tau, params), reference(state, tau, params), atol=2e-5, rtol=0
        )
    trainer.train_step()
    trainer.save_checkpoint()
    resumed = Trainer(config, tmp_path / "run")
    resumed.load_checkpoint()
    resumed.train(progress=False)  # does not load the parent again over the trained weights
    export_model(resumed, tmp_path / "model", {})
    parent = json.loads((tmp_path / "model" / "model.json").read_text())["initialised_from"]
    assert parent["weights_sha256"] == saved["weights_sha256"]
    assert parent["steps"] == saved["training"]["steps"]


def test_a_wider_run_grows_the_saved_model_into_the_same_value_and_then_trains_the_new_units(tmp_path):
    """init_from the shipped model into a run 32 units wider: V and ∇V are the saved model's (the new
    units' outgoing weights are zero), the parent records the growth, and one step moves the new units."""
    from filters import load_value_function

    shipped = REPO / "trained_models" / "human_robot"
    old = json.loads((shipped / "model.json").read_text())["network"]["hidden_width"]
    config = default_config(
        "human_robot", hidden_width=old + 32, steps=2, batch_size=256, checkpoint_minutes=60, init_from=str(shipped)
    )
    trainer = Trainer(config, tmp_path / "run")
    parent = trainer.initialise_from_model(shipped)
    assert parent["widened_from_hidden_width"] == old
    generator = torch.Generator().manual_seed(3)
    state = torch.rand(400, 2, generator=generator) * 4 - 2
    params = torch.rand(400, 3, generator=generator) * torch.tensor([4.0, 4.0, 1.0]) - torch.tensor([2.0, 2.0, 0.0])
    tau = torch.rand(400, generator=generator) * 1.5
    reference = load_value_function(shipped).network
    grown = trainer.network.folded()
    with torch.no_grad():
        torch.testing.assert_close(
            trainer.network(state, tau, params), reference(state, tau, params), atol=2e-5, rtol=0
        )
    values, gradient = grown.value_and_state_gradient(state, tau, params)
    expected_values, expected_gradient = reference.value_and_state_gradient(state, tau, params)
    torch.testing.assert_close(values, expected_values, atol=2e-5, rtol=0)
    torch.testing.assert_close(gradient, expected_gradient, atol=2e-4, rtol=0)
    assert torch.count_nonzero(trainer.network.output.weight[0, old:]) == 0
    trainer.train_step()
    assert torch.count_nonzero(trainer.network.output.weight[0, old:]) > 0
    with pytest.raises(ValueError, match=f"below the network's {old + 32}"):
        grown.widened(old)


def test_a_start_from_a_model_of_another_shape_or_scenario_is_refused(tmp_path, monkeypatch, capsys):
    shipped = REPO / "trained_models" / "air3d"
    with pytest.raises(ValueError, match="hidden_width"):
        Trainer(small_config(init_from=str(shipped)), tmp_path / "a").initialise_from_model(shipped)
    human = TrainConfig("human_robot", steps=2, batch_size=64, checkpoint_minutes=60)
    with pytest.raises(ValueError, match="of 'air3d', the run of 'human_robot'"):
        Trainer(human, tmp_path / "b").initialise_from_model(shipped)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit):
        main([*SMALL_CLI, "--init-from", str(tmp_path / "nothing"), "--no-progress"])
    error = capsys.readouterr().err
    assert "--init-from" in error and "is missing" in error


def test_margins_widen_the_sampled_beta_and_tau_ranges_only():
    """param_margin / horizon_margin move the edges of what training sees beyond the served ranges
    (β ∈ [−1.5, 1.5] widened by 0.1 · 3 on each side, τ up to 1.1 T), without changing the states."""
    trainer = Trainer(
        small_config(steps=10, curriculum_fraction=0.1, batch_size=20_000, param_margin=0.1, horizon_margin=0.1),
        "unused",
    )
    state, tau, params = trainer.sample_batch(step=5)
    assert params.min() < -1.5 - 0.2 and params.max() > 1.5 + 0.2
    assert params.min() >= -1.8 and params.max() <= 1.8
    assert tau.max() > 1.05 and tau.max() <= 1.1 + 1e-6
    assert state[:, :2].abs().max() <= 1.0
    plain = Trainer(small_config(steps=10, curriculum_fraction=0.1, batch_size=20_000), "unused")
    _, plain_tau, plain_params = plain.sample_batch(step=5)
    assert plain_params.abs().max() <= 1.5 and plain_tau.max() <= 1.0


def test_near_target_samples_lie_where_the_target_says():
    """near_target_fraction of the uniform samples satisfy l ≤ near_target_level (Air3D: ‖(x1, x2)‖
    ≤ 0.5, 20 % of the box's area), the rest stay uniform; per-parameter margins must match the count."""
    trainer = Trainer(small_config(batch_size=4000, near_target_fraction=0.5, near_target_level=0.25), "unused")
    state, _, params = trainer.sample_batch(step=0)
    radius = state[:, :2].norm(dim=1)
    assert (radius[:2000] <= 0.5 + 1e-6).all()
    assert 0.1 < (radius[2000:] <= 0.5).float().mean() < 0.3
    assert Trainer(small_config(param_margin=[0.2]), "unused").param_sampling_bounds[0] == pytest.approx([-2.1])
    with pytest.raises(ValueError, match="param_margin has 2 entries; air3d has 1 parameters"):
        Trainer(small_config(param_margin=[0.1, 0.1]), "unused")
    with pytest.raises(RuntimeError, match="raise near_target_level"):
        Trainer(small_config(near_target_fraction=0.5, near_target_level=-0.3), "unused").sample_batch(step=0)


def test_near_state_samples_lie_in_their_box_and_near_the_target():
    """near_state_fraction of the batch has its state in near_state_box (cut to the state box) and
    l ≤ near_target_level; the near-target samples before it and the uniform ones after stay
    as they were; a box of the wrong shape, or outside the state box, is refused by name."""
    options = {"hidden_width": 16, "hidden_layers": 1, "batch_size": 4000, "near_target_fraction": 0.5}
    box = [[1.5, -0.3], [2.1, 0.3]]
    config = TrainConfig("human_robot", near_target_level=1.1, near_state_fraction=0.25, near_state_box=box, **options)
    trainer = Trainer(config, "unused")
    state, _, params = trainer.sample_batch(step=0)
    near = state[2000:3000]
    assert (near[:, 0] >= 1.5).all() and (near[:, 0] <= 2.0).all() and (near[:, 1].abs() <= 0.3).all()
    assert (trainer.system.terminal_value(near, params[2000:3000]) <= 1.1).all()
    in_box = lambda s: ((s[:, 0] >= 1.5) & (s[:, 1].abs() <= 0.3)).float().mean()  # noqa: E731
    assert in_box(state[:2000]) < 0.1 and in_box(state[3000:]) < 0.1  # 2.25 % of the box's area
    assert (trainer.system.terminal_value(state[:2000], params[:2000]) <= 1.1).all()
    for wrong, names in (([[1.5, -0.3, 0.0], [2.1, 0.3, 1.0]], "2 entries each"), ([[3, 3], [4, 4]], "misses")):
        with pytest.raises(ValueError, match=names):
            Trainer(TrainConfig("human_robot", near_state_fraction=0.1, near_state_box=wrong, **options), "unused")
    with pytest.raises(ValueError, match="near_state_box"):
        TrainConfig("human_robot", near_state_fraction=0.1, **options)  # a fraction needs a box
    with pytest.raises(ValueError, match="near_state_fraction"):
        TrainConfig("human_robot", near_state_fraction=0.5, near_state_box=box, **options)  # 0.5 + 0.5 ≥ 1


def test_near_state_samples_may_be_held_to_a_param_box_and_early_tau():
    """With near_param_box and near_tau_max (and no state box) the near samples keep their β in
    the box, the evenly-in-w share included, and τ ≤ near_tau_max, over the whole state box; the
    other samples still cover the whole β range and τ up to the curriculum's; a box of the wrong
    shape or outside the β range is refused by name."""
    options = {"hidden_width": 16, "hidden_layers": 1, "batch_size": 4000, "near_target_fraction": 0.5}
    focus = {"near_param_box": [[-2.0, -2.0, 0.84], [2.0, 2.0, 0.95]], "near_tau_max": 0.4}
    config = TrainConfig(
        "human_robot", near_target_level=1.1, near_state_fraction=0.25, encoded_param_fraction=0.5, **options, **focus
    )
    trainer = Trainer(config, "unused")
    state, tau, params = trainer.sample_batch(step=10**6)
    near = slice(2000, 3000)
    assert (params[near, 2] >= 0.84).all() and (params[near, 2] <= 0.95).all()
    assert (tau[near] <= 0.4).all() and tau[near].max() > 0.35
    assert (trainer.system.terminal_value(state[near], params[near]) <= 1.1).all()
    assert ((params[:2000, 2] < 0.84) | (params[:2000, 2] > 0.95)).float().mean() > 0.5
    assert tau[:2000].max() > 1.0 and tau[3000:].max() > 1.0
    for wrong, names in (([[0.8], [0.9]], "3 entries each"), ([[-2, -2, 1.5], [2, 2, 2.0]], "misses the β range")):
        with pytest.raises(ValueError, match=names):
            Trainer(TrainConfig("human_robot", near_state_fraction=0.1, near_param_box=wrong, **options), "unused")
    with pytest.raises(ValueError, match="near_tau_max"):
        TrainConfig("human_robot", near_state_fraction=0.1, near_tau_max=-1.0, **options)


def test_encoded_param_samples_cover_the_human_arc_width_evenly():
    """With encoded_param_fraction = 1 the human's arc half-width w(b) is uniform over its range,
    where uniform b leaves the steep part (w from 0.8 to 2.0 rad, b in 0.85–0.95) nearly empty."""
    encoded = Trainer(
        TrainConfig(
            "human_robot",
            hidden_width=16,
            hidden_layers=1,
            batch_size=20_000,
            param_encoding="system",
            encoded_param_fraction=1.0,
        ),
        "unused",
    )
    _, _, params = encoded.sample_batch(step=0)
    widths = encoded.system.network_params(params)[:, 2]
    low, high = encoded.system.network_param_bounds[2]
    assert params[:, 2].min() >= 0 and params[:, 2].max() <= 1
    counts = torch.histc(widths, bins=4, min=low, max=high)
    assert (counts / len(widths) - 0.25).abs().max() < 0.02
    steep = ((widths > 0.8) & (widths < 2.0)).float().mean()
    assert steep == pytest.approx((2.0 - 0.8) / (high - low), abs=0.02)
    plain = Trainer(TrainConfig("human_robot", hidden_width=16, hidden_layers=1, batch_size=20_000), "unused")
    _, _, plain_params = plain.sample_batch(step=0)
    plain_widths = plain.system.network_params(plain_params)[:, 2]
    assert ((plain_widths > 0.8) & (plain_widths < 2.0)).float().mean() < 0.12
    with pytest.raises(ValueError, match="state_origins"):
        Trainer(small_config(relative_inputs=True), "unused")  # Air3D names no state measured from β


def test_relative_inputs_fold_into_the_saved_network_exactly(tmp_path):
    """A network that reads p − p_H is saved as a plain one with the map folded into its first
    layer: the loaded model gives the trained network's V and ∇V, and every input path agrees."""
    from filters import load_value_function
    from filters.training import export_model

    config = TrainConfig(
        "human_robot",
        hidden_width=32,
        hidden_layers=2,
        steps=5,
        batch_size=256,
        param_encoding="system",
        relative_inputs=True,
        checkpoint_minutes=60,
    )
    trainer = Trainer(config, tmp_path / "run")
    trainer.train(progress=False)
    generator = torch.Generator().manual_seed(3)
    state = torch.rand(400, 2, generator=generator) * 4 - 2
    params = torch.rand(400, 3, generator=generator) * torch.tensor([4.0, 4.0, 1.0]) - torch.tensor([2.0, 2.0, 0.0])
    tau = torch.rand(400, generator=generator) * 1.5
    # the relative feature is x − p_H, centred, at x's scale: features (x − h) / 2 for the human
    features = trainer.network.encode(state, tau, params)
    torch.testing.assert_close(features[:, :2], (state - params[:, :2]) / 2)
    leaf = state.clone().requires_grad_(True)
    value = trainer.network(leaf, tau, params)
    (gradient,) = torch.autograd.grad(value.sum(), leaf)
    fast_value, fast_gradient = trainer.network.value_and_state_gradient(state, tau, params)
    torch.testing.assert_close(fast_value, value.detach(), atol=1e-6, rtol=0)
    torch.testing.assert_close(fast_gradient, gradient, atol=1e-5, rtol=0)
    export_model(trainer, tmp_path / "model", {})
    loaded = load_value_function(tmp_path / "model")
    assert not loaded.network.relative_inputs
    at_horizon = torch.full((400,), 1.2)
    leaf = state.clone().requires_grad_(True)
    value = trainer.network(leaf, at_horizon, params)
    (gradient,) = torch.autograd.grad(value.sum(), leaf)
    for rows in (1, 400):  # the numpy path (small batches) and torch (large)
        ours, ours_gradient = loaded.value_and_gradient(state[:rows].numpy(), params[:rows].numpy(), horizon=1.2)
        np.testing.assert_allclose(ours, value.detach().numpy()[:rows], atol=2e-6)
        np.testing.assert_allclose(ours_gradient, gradient.numpy()[:rows], atol=2e-5)


def test_residual_vanishes_for_the_exact_value_of_a_static_target():
    """At τ = 0 the exact-BC network equals l; with a zero correction, V ≡ l for all τ, and the
    residual is max(−H(x, ∇l), 0): zero exactly where the evader can keep the distance from shrinking."""
    trainer = Trainer(small_config(), "unused")
    with torch.no_grad():
        trainer.network.output.weight.zero_()
        trainer.network.output.bias.zero_()
    state = torch.tensor([[0.5, 0.0, 0.0], [0.5, 0.0, math.pi]])  # pursuer ahead, same / opposite heading
    tau = torch.tensor([0.5, 0.5])
    params = torch.zeros(2, 1)
    residual, value = hji_residual(trainer.network, state, tau, params)
    torch.testing.assert_close(value, torch.tensor([0.25, 0.25]))
    # same heading: closing speed 0 → H = 0; head-on: the pursuer closes at 1.5 m/s → H = −1.5
    torch.testing.assert_close(residual.detach(), torch.tensor([0.0, 1.5]), atol=1e-5, rtol=0)


def test_cli_refuses_to_overwrite_a_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    args = [*SMALL_CLI, "--run-dir", str(run), "--out", str(tmp_path / "model"), "--no-progress"]
    assert main(args) == 0
    assert (tmp_path / "model" / "model.json").exists()
    assert (run / "losses.csv").exists()
    with pytest.raises(SystemExit):
        main(args)
    with pytest.raises(SystemExit):  # the finished run's model is there
        main([*args, "--resume"])
    assert main([*args, "--resume", "--overwrite"]) == 0  # the same options again are the same run


def test_the_default_output_is_the_run_folder_not_the_shipped_model(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*SMALL_CLI, "--no-progress"]) == 0
    assert (tmp_path / "runs" / "air3d" / "model" / "model.json").exists()
    assert not (tmp_path / "trained_models").exists()


def test_a_folder_holding_a_model_is_only_written_with_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    shipped = tmp_path / "trained_models" / "air3d"
    shutil.copytree(REPO / "trained_models" / "air3d", shipped)
    before = {path.name: path.read_bytes() for path in shipped.iterdir()}
    args = [*SMALL_CLI, "--run-dir", str(tmp_path / "run"), "--out", str(shipped), "--no-progress"]
    with pytest.raises(SystemExit) as refused:
        main(args)
    assert refused.value.code == 2
    assert str(shipped) in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before training, not after
    assert {path.name: path.read_bytes() for path in shipped.iterdir()} == before
    assert main([*args, "--overwrite"]) == 0
    assert json.loads((shipped / "model.json").read_text())["training_config"]["steps"] == 3


def test_resume_refuses_a_checkpoint_of_another_scenario(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    run = str(tmp_path / "run")
    assert main([*SMALL_CLI, "--run-dir", run, "--no-progress"]) == 0
    with pytest.raises(SystemExit) as refused:
        main(["rocket_landing", "--resume", "--run-dir", run, "--out", str(tmp_path / "rocket"), "--no-progress"])
    assert refused.value.code == 2
    message = capsys.readouterr().err
    assert "'air3d'" in message and "'rocket_landing'" in message
    assert not (tmp_path / "rocket").exists()


@pytest.mark.parametrize(
    "option",
    [
        ["--seed", "1"],
        ["--steps", "5"],
        ["--batch-size", "32"],
        ["--learning-rate", "0.001"],
        ["--hidden-width", "8"],
        ["--hidden-layers", "1"],
        ["--config", "CONFIG"],
    ],
    ids=lambda option: option[0],
)
def test_resume_refuses_options_that_change_the_training(tmp_path, monkeypatch, capsys, option):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "CONFIG").write_text(json.dumps({"focus_fraction": 0.25}))
    run = ["--run-dir", str(tmp_path / "run"), "--no-progress"]
    assert main([*SMALL_CLI, "--steps", "2", *run]) == 0  # (a later --steps wins)
    checkpoint = (tmp_path / "run" / "checkpoint.pt").read_bytes()
    with pytest.raises(SystemExit) as refused:
        main(["air3d", "--resume", *option, *run, "--out", str(tmp_path / "resumed")])
    assert refused.value.code == 2
    message = capsys.readouterr().err
    named = "focus_fraction in --config" if option[0] == "--config" else f"{option[0]} {option[1]}"
    assert named in message and "--resume" in message
    assert (tmp_path / "run" / "checkpoint.pt").read_bytes() == checkpoint
    assert not (tmp_path / "resumed").exists()


def test_resume_accepts_the_same_options_and_session_settings(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = ["--run-dir", str(tmp_path / "run"), "--no-progress"]
    assert main([*SMALL_CLI, *run]) == 0
    out = tmp_path / "elsewhere"
    assert main([*SMALL_CLI, *run, "--resume", "--threads", "1", "--device", "cpu", "--out", str(out)]) == 0
    recorded = json.loads((out / "model.json").read_text())["training_config"]
    assert (recorded["steps"], recorded["batch_size"], recorded["threads"]) == (3, 64, 1)


def test_the_checkpoint_keeps_the_residual_focus_points(tmp_path):
    trainer = Trainer(small_config(focus_fraction=0.5), tmp_path)
    trainer.save_checkpoint()  # before the first step there are none
    fresh = Trainer(small_config(focus_fraction=0.5), tmp_path)
    fresh.load_checkpoint()
    assert fresh._focus is None
    for _ in range(3):
        trainer.train_step()
    trainer.save_checkpoint()
    fresh.load_checkpoint()
    assert fresh._focus is not None and len(fresh._focus) == 3
    for loaded, kept in zip(fresh._focus, trainer._focus, strict=True):
        torch.testing.assert_close(loaded, kept, rtol=0, atol=0)
    assert len(fresh._focus[0]) == 128  # half of the batch of 256


def test_a_killed_run_resumes_to_the_weights_of_an_uninterrupted_one(tmp_path):
    """Real processes: one is killed (SIGKILL, so no clean-up runs) after a checkpoint and
    resumed; it must end bit for bit where a run that was never interrupted ends."""
    steps = 600
    (tmp_path / "config.json").write_text(json.dumps({"checkpoint_every_steps": 50, "log_every": 10}))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}

    def command(run, *extra):
        return [
            sys.executable,
            str(REPO / "train_filter.py"),
            "air3d",  # the shipped recipe: residual focus on (focus_fraction 0.5)
            *("--steps", str(steps), "--hidden-width", "16", "--hidden-layers", "2", "--batch-size", "128"),
            *("--threads", "1", "--config", str(tmp_path / "config.json"), "--no-progress"),
            *("--run-dir", str(tmp_path / run), *extra),
        ]

    def start(run, *extra):
        log = open(tmp_path / f"{run}.log", "a")
        return subprocess.Popen(command(run, *extra), cwd=tmp_path, env=env, stdout=log, stderr=log)

    straight = start("straight")
    killed = start("killed")
    checkpoint = tmp_path / "killed" / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not checkpoint.exists():
        assert killed.poll() is None, (tmp_path / "killed.log").read_text()
        assert time.monotonic() < deadline, "no checkpoint within two minutes"
        time.sleep(0.005)
    time.sleep(0.02)  # a few steps past the checkpoint, which the resumed run redoes
    killed.send_signal(signal.SIGKILL)
    assert killed.wait() == -signal.SIGKILL
    reached = torch.load(checkpoint, weights_only=True)["step"]
    assert 0 < reached < steps and not (tmp_path / "killed" / "model").exists(), "killed too late"

    resumed = subprocess.run(command("killed", "--resume"), cwd=tmp_path, env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resumed {tmp_path / 'killed'} at step {reached}/{steps}" in resumed.stdout
    assert straight.wait(timeout=120) == 0, (tmp_path / "straight.log").read_text()

    expected = load_file(tmp_path / "straight" / "model" / "model.safetensors")
    actual = load_file(tmp_path / "killed" / "model" / "model.safetensors")
    assert expected.keys() == actual.keys()
    for name, tensor in expected.items():
        torch.testing.assert_close(actual[name], tensor, rtol=0, atol=0)
    assert logged_steps(tmp_path / "killed" / "losses.csv") == list(range(10, steps + 1, 10))


def test_resume_drops_the_log_rows_past_the_checkpoint(tmp_path):
    first = Trainer(small_config(log_every=5), tmp_path)
    for _ in range(20):
        first.train_step()
    first.save_checkpoint()
    # what the killed session had logged: on to step 30, the last row cut short by the kill
    rows = "".join(f"{step},0.1,1e-4,0.5,1.0,1000\n" for step in range(5, 35, 5))
    (tmp_path / "losses.csv").write_text("step,loss,learning_rate,tau_max,elapsed_s,samples_per_s\n" + rows + "35,0.")
    second = Trainer(small_config(log_every=5), tmp_path)
    second.load_checkpoint()
    second.train(progress=False)
    assert logged_steps(tmp_path / "losses.csv") == list(range(5, 45, 5))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "not a checkpoint"])
def test_cli_names_a_corrupt_checkpoint(tmp_path, monkeypatch, capsys, damage):
    monkeypatch.chdir(tmp_path)
    args = [*SMALL_CLI, "--run-dir", str(tmp_path / "run"), "--no-progress"]
    assert main(args) == 0
    checkpoint = tmp_path / "run" / "checkpoint.pt"
    if damage == "truncated":
        checkpoint.write_bytes(checkpoint.read_bytes()[: checkpoint.stat().st_size // 2])
    elif damage == "garbage":
        checkpoint.write_bytes(b"garbage")
    else:
        torch.save({"weights": torch.zeros(3)}, checkpoint)
    with pytest.raises(SystemExit) as refused:
        main([*args, "--resume", "--overwrite"])
    assert refused.value.code == 2
    message = capsys.readouterr().err
    assert str(checkpoint) in message and "corrupt" in message


@pytest.mark.parametrize(
    "name, value",
    [
        ("steps", 0),
        ("batch_size", 0),
        ("hidden_width", 0),
        ("hidden_layers", 0),
        ("steps", 2.5),
        ("batch_size", True),
        ("learning_rate", 0.0),
        ("learning_rate", float("nan")),
        ("final_learning_rate", float("inf")),
        ("final_learning_rate", -1e-5),
        ("focus_fraction", 1.0),
        ("focus_fraction", -0.1),
        ("focus_noise", -0.01),
        ("curriculum_fraction", 0.0),
        ("curriculum_fraction", 1.5),
        ("checkpoint_minutes", 0.0),
        ("checkpoint_minutes", float("nan")),
        ("checkpoint_every_steps", -1),
        ("log_every", 0),
        ("threads", -1),
        ("omega0", 0.0),
        ("loss", "l3"),
        ("seed", 1.5),
        ("extra", []),
        ("param_margin", -0.1),
        ("horizon_margin", 0.6),
        ("param_margin", [0.1, "x"]),
        ("near_target_fraction", 1.0),
        ("near_target_level", float("nan")),
        ("encoded_param_fraction", 1.5),
        ("near_state_fraction", 1.0),
        ("near_state_box", "the goal"),
        ("near_param_box", [[0.0]]),
        ("near_tau_max", float("inf")),
        ("param_encoding", ""),
        ("relative_inputs", 1),
        ("warmup_steps", -1),
        ("init_from", 3),
    ],
)
def test_invalid_settings_are_refused_naming_the_field(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be .*, got {re.escape(repr(value))}$"):
        small_config(**{name: value})
    config = small_config()
    setattr(config, name, value)  # changed after construction: the trainer checks again
    with pytest.raises(ValueError, match=name):
        Trainer(config, "unused")


def test_the_shipped_and_the_default_settings_are_valid():
    for path in sorted((REPO / "trained_models").glob("*/model.json")):
        TrainConfig.from_dict(json.loads(path.read_text())["training_config"])
    for scenario in ("air3d", "rocket_landing", "human_robot", "three_vehicle"):
        default_config(scenario)


@pytest.mark.parametrize(
    "option, field",
    [
        (["--steps", "0"], "steps"),
        (["--batch-size", "0"], "batch_size"),
        (["--hidden-width", "0"], "hidden_width"),
        (["--hidden-layers", "-1"], "hidden_layers"),
        (["--learning-rate", "nan"], "learning_rate"),
        (["--threads", "-2"], "threads"),
    ],
)
def test_cli_refuses_invalid_settings(tmp_path, monkeypatch, capsys, option, field):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as refused:
        main([*SMALL_CLI, *option, "--no-progress"])
    assert refused.value.code == 2
    assert f"{field} must be" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_unknown_options_are_refused():
    with pytest.raises(ValueError, match="unknown training options"):
        default_config("air3d", hidden_widht=3)
    assert unknown_fields({"scenario": "air3d", "zz": 1, "hidden_widht": 3}) == ["hidden_widht", "zz"]


def test_the_same_run_rule_lets_only_the_session_settings_differ():
    saved = {"scenario": "air3d", "steps": 40, "seed": 0, "device": "cpu", "threads": 0}
    asked = {"seed": 1, "steps": 40, "device": "cuda", "threads": 2, "focus_noise": 0.05}
    assert changed_training_fields(saved, asked) == ["seed", "focus_noise"]  # in asked's order; absent counts


def test_a_non_finite_loss_stops_training_without_touching_the_weights(tmp_path):
    trainer = Trainer(small_config(), tmp_path)
    before = {k: v.clone() for k, v in trainer.network.state_dict().items()}
    original = trainer.system.target
    trainer.system.target = lambda state, params: original(state, params) * float("nan")
    with pytest.raises(FloatingPointError, match="non-finite"):
        trainer.train_step()
    for name, tensor in trainer.network.state_dict().items():
        torch.testing.assert_close(tensor, before[name])


def test_default_threads_leave_one_core_to_the_rest_of_the_machine(monkeypatch):
    from filters.training import trainer

    for cores, world_size, expected in ((1, 1, 1), (2, 1, 1), (16, 1, 15), (16, 4, 3), (2, 2, 1)):
        monkeypatch.setattr(trainer.os, "sched_getaffinity", lambda pid, n=cores: set(range(n)))
        assert trainer.default_threads(world_size) == expected, (cores, world_size)


class GustyCart:
    """x'' = u + d, |u| ≤ 1, |d| ≤ β with β ∈ [0.05, 0.5]: the disturbance set is empty at β < 0."""

    @staticmethod
    def make():
        from dataclasses import dataclass

        from array_api_compat import array_namespace

        from safe_envs.systems import Box, ControlAffineSystem
        from safe_envs.systems.base import constant_bound

        @dataclass(eq=False)
        class Cart(ControlAffineSystem):
            name = "gusty_cart"
            state_names = ("x", "v")
            beta_names = ("gust",)
            control_names = ("thrust",)
            disturbance_names = ("gust",)
            state_bounds = ((-1.0, 1.0), (-1.0, 1.0))
            beta_bounds = ((0.05, 0.5),)
            nominal_beta = (0.2,)
            horizon = 2.0
            problem = "avoid"

            def __post_init__(self) -> None:
                self.control_set = Box(constant_bound(-1.0), constant_bound(1.0), dim=1)
                self.disturbance_set = Box(lambda x, b: -b[..., :1], lambda x, b: b[..., :1], dim=1)

            def drift(self, state, params):
                xp = array_namespace(state)
                return xp.stack([state[..., 1], 0 * state[..., 1]], axis=-1)

            def control_matrix(self, state, params):
                xp = array_namespace(state)
                zero = xp.zeros_like(state[..., 0])
                return xp.stack([zero, zero + 1.0], axis=-1)[..., None]

            def disturbance_matrix(self, state, params):
                return self.control_matrix(state, params)

            def target(self, state, params):
                return 1.0 - abs(state[..., 0])

        return Cart()


def test_a_param_margin_that_empties_an_input_set_is_refused():
    """Widening β ∈ [0.05, 0.5] by 20 % of its width reaches β = −0.04, where |d| ≤ β is empty;
    by 10 % (β ≥ 0.005) the set stays whole and the bounds are made."""
    from filters.training.sampling import SamplingBounds

    system = GustyCart.make()
    with pytest.raises(ValueError, match=r"param_margin widens β .* disturbance set is empty"):
        SamplingBounds.of(system, small_config(param_margin=0.2))
    bounds = SamplingBounds.of(system, small_config(param_margin=0.1))
    np.testing.assert_allclose(bounds.params[0], [0.005], rtol=0, atol=1e-12)
    assert system.disturbance_set.empty_at(np.zeros((3, 2)), np.array([[0.1], [-0.01], [0.0]])).tolist() == [
        False,
        True,
        False,
    ]
