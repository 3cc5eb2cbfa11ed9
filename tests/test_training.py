"""The trainer: resumable with nothing lost, configuration checked, residual correct."""

import math

import pytest
import torch

from filters.training import TrainConfig, Trainer, default_config, hji_residual, main

torch.set_num_threads(1)


def small_config(**overrides):
    values = dict(hidden_width=32, hidden_layers=2, steps=40, batch_size=256, checkpoint_minutes=60)
    values.update(overrides)
    return TrainConfig("air3d", **values)


def test_resume_reproduces_an_uninterrupted_run(tmp_path):
    straight = Trainer(small_config(), tmp_path / "straight")
    straight.train(progress=False)

    first = Trainer(small_config(steps=40), tmp_path / "resumed")
    for _ in range(15):
        first.train_step()
    first.save_checkpoint()
    del first  # "killed"
    second = Trainer(small_config(), tmp_path / "resumed")
    second.load_checkpoint()
    assert second.step == 15
    second.train(progress=False)
    for name, tensor in straight.network.state_dict().items():
        torch.testing.assert_close(second.network.state_dict()[name], tensor, rtol=0, atol=0)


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


def test_cli_refuses_to_overwrite_a_run(tmp_path):
    run = tmp_path / "run"
    args = [
        "air3d",
        "--steps",
        "3",
        "--batch-size",
        "64",
        "--hidden-width",
        "16",
        "--hidden-layers",
        "2",
        "--run-dir",
        str(run),
        "--out",
        str(tmp_path / "model"),
        "--no-progress",
    ]
    assert main(args) == 0
    assert (tmp_path / "model" / "model.json").exists()
    assert (run / "losses.csv").exists()
    with pytest.raises(SystemExit):
        main(args)
    assert main([*args, "--resume", "--steps", "5"]) == 0


def test_unknown_options_are_refused():
    with pytest.raises(ValueError, match="unknown training options"):
        default_config("air3d", hidden_widht=3)


def test_a_non_finite_loss_stops_training_without_touching_the_weights(tmp_path):
    trainer = Trainer(small_config(), tmp_path)
    before = {k: v.clone() for k, v in trainer.network.state_dict().items()}
    original = trainer.system.target
    trainer.system.target = lambda state, params: original(state, params) * float("nan")
    with pytest.raises(FloatingPointError, match="non-finite"):
        trainer.train_step()
    for name, tensor in trainer.network.state_dict().items():
        torch.testing.assert_close(tensor, before[name])
