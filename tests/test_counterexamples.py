"""Counterexamples of a model's own play, and training that holds V to them."""

import re

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.counterexamples import collect_counterexamples, main, outcome_ahead
from filters.assurance.model_rollouts import rollout_min_target
from filters.assurance.outcome import ClosedLoopOutcome
from filters.assurance.sampling import sample_domain
from filters.training import TrainConfig, Trainer, export_model
from filters.training.counterexample_points import Counterexamples

torch.set_num_threads(1)


def small_config(**overrides):
    values = dict(hidden_width=32, hidden_layers=2, steps=30, batch_size=256, checkpoint_minutes=60)
    values.update(overrides)
    return TrainConfig("air3d", **values)


@pytest.fixture(scope="module")
def rough_model(tmp_path_factory):
    """An Air3D network trained 20 steps: it calls many states safe that its own play loses."""
    root = tmp_path_factory.mktemp("rough")
    trainer = Trainer(small_config(steps=20), root / "run")
    return load_value_function(export_model(trainer, root / "model", trainer.train(progress=False)))


def test_the_points_lie_on_contradicted_rollouts_with_the_outcome_ahead_of_each(rough_model):
    """Each start is a sample the model calls safe whose certificate rollout enters the target; its
    first point is the start at τ = T with that rollout's outcome, and the outcome ahead can only
    rise along the rollout (a minimum over less and less of it)."""
    vf, samples, seed, dt, every = rough_model, 600, 3, 0.02, 5
    found = collect_counterexamples(vf, samples, seed, dt=dt, every=every)
    states, params = sample_domain(vf, samples, np.random.default_rng(seed))
    values = vf.value(states, params)
    outcome = rollout_min_target(vf, states, params, dt)
    contradicted = np.flatnonzero((values > 0) & (outcome <= 0))
    assert 5 <= len(contradicted) < samples, "the cases must hold contradicted and other rollouts"
    np.testing.assert_array_equal(np.unique(found.start), contradicted)
    recorded = np.arange(0, int(round(vf.horizon / dt)) + 1, every)
    recorded = recorded[vf.horizon - dt * recorded > 0]  # τ = 0 is l itself: nothing to hold
    per_start = len(recorded)
    assert len(found) == per_start * len(contradicted)
    first = np.flatnonzero(np.r_[True, found.start[1:] != found.start[:-1]])
    np.testing.assert_allclose(found.tau[first], vf.horizon)
    np.testing.assert_allclose(found.state[first], states[found.start[first]], atol=1e-6)
    np.testing.assert_allclose(found.bound[first], outcome[found.start[first]], atol=1e-5)
    assert np.all(found.bound[first] <= 1e-6)
    along = found.bound.reshape(len(contradicted), per_start)
    assert np.all(np.diff(along, axis=1) >= -1e-12)
    np.testing.assert_allclose(found.tau[:per_start], vf.horizon - dt * recorded)


def test_the_file_round_trips_and_bad_files_are_refused(rough_model, tmp_path):
    found = collect_counterexamples(rough_model, 300, 1, dt=0.05, every=4)
    path = found.save(tmp_path / "points.npz")
    again = Counterexamples.load(path, rough_model.system)
    for name in ("state", "tau", "params", "bound", "start"):
        np.testing.assert_array_equal(getattr(again, name), getattr(found, name))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Counterexamples.load(tmp_path / "none.npz", rough_model.system)
    np.savez(tmp_path / "short.npz", state=found.state[:, :2], tau=found.tau, params=found.params, bound=found.bound,
             start=found.start)  # fmt: skip
    with pytest.raises(ValueError, match=re.escape("state has shape")):
        Counterexamples.load(tmp_path / "short.npz", rough_model.system)


def test_the_outcome_ahead_of_a_reach_avoid_rollout_is_that_of_a_rollout_begun_there():
    """For the rocket (reach with the ground as constraint) the outcome ahead of step k equals the
    certificate's outcome of the path from k on, computed forwards by ClosedLoopOutcome."""
    system = load_value_function("rocket_landing").system
    rng = np.random.default_rng(5)
    low, high = system.state_low, system.state_high
    path = torch.as_tensor(rng.uniform(low, high, (40, 12, system.state_dim)))
    path[:, :, 1] = torch.as_tensor(rng.uniform(-5.0, 30.0, (40, 12)))  # near the ground and the pad
    params = torch.as_tensor(rng.uniform(system.beta_low, system.beta_high, (40, system.beta_dim)))
    ahead = outcome_ahead(system, path, params)
    for k in range(path.shape[1]):
        forwards = ClosedLoopOutcome(system)
        for s in range(k, path.shape[1]):
            forwards.observe(path[:, s], params)
        np.testing.assert_allclose(ahead[:, k].numpy(), forwards.lowest.numpy(), atol=1e-12)
    assert (ahead[:, :-1] != torch.flip(torch.cummin(torch.flip(ahead, [1]), 1).values, [1])[:, :-1]).any()


def test_the_rocket_counterexamples_start_at_its_certificate_outcomes():
    """A reach-avoid model's points: each start is a state it calls reachable whose rollout misses,
    and the first point's bound is that rollout's outcome (> 0)."""
    vf, samples, seed, dt = load_value_function("rocket_landing"), 300, 4, 0.02
    found = collect_counterexamples(vf, samples, seed, dt=dt, every=10)
    states, params = sample_domain(vf, samples, np.random.default_rng(seed))
    outcome = rollout_min_target(vf, states, params, dt)
    contradicted = np.flatnonzero((vf.value(states, params) < 0) & (outcome > 0))
    assert len(contradicted) >= 1
    np.testing.assert_array_equal(np.unique(found.start), contradicted)
    first = np.flatnonzero(np.r_[True, found.start[1:] != found.start[:-1]])
    np.testing.assert_allclose(found.bound[first], outcome[found.start[first]], atol=1e-5)
    assert np.all(found.bound[first] > 0)


def test_training_on_counterexamples_lowers_v_where_it_promises_more_than_its_play(tmp_path):
    """With bounds 0.3 below V at fixed points, the hinge pulls V down there; without it the same
    run leaves them where the HJI loss takes them."""
    base = Trainer(small_config(steps=1), tmp_path / "base")
    rng = np.random.default_rng(0)
    system = base.system
    state = rng.uniform(system.state_low, system.state_high, (256, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (256, system.beta_dim))
    tau = np.full(256, system.horizon)

    def excess(trainer):
        with torch.no_grad():
            as_tensor = lambda array: torch.as_tensor(array, dtype=torch.float32)  # noqa: E731
            v = trainer.network(as_tensor(state), as_tensor(tau), as_tensor(params)).double().numpy()
        return float(np.mean(np.maximum(v - bound, 0.0)))

    with torch.no_grad():
        as_tensor = lambda array: torch.as_tensor(array, dtype=torch.float32)  # noqa: E731
        start = base.network(as_tensor(state), as_tensor(tau), as_tensor(params)).double().numpy()
    bound = start - 0.3
    path = Counterexamples(state, tau, params, bound, np.arange(256)).save(tmp_path / "points.npz")
    holding = dict(counterexamples=str(path), counterexample_weight=20.0, counterexample_batch=256)
    held = Trainer(small_config(steps=150, **holding), tmp_path / "held")
    free = Trainer(small_config(steps=150), tmp_path / "free")
    held.train(progress=False)
    free.train(progress=False)
    assert excess(held) < 0.5 * excess(free), (excess(held), excess(free))


def test_a_run_refuses_a_changed_counterexamples_file_on_resume(rough_model, tmp_path):
    path = collect_counterexamples(rough_model, 300, 2, dt=0.05, every=4).save(tmp_path / "points.npz")
    config = small_config(counterexamples=str(path), counterexample_weight=1.0)
    first = Trainer(config, tmp_path / "run")
    first.train_step()
    first.save_checkpoint()
    changed = Counterexamples.load(path, rough_model.system)
    Counterexamples(changed.state, changed.tau, changed.params, changed.bound - 0.1, changed.start).save(path)
    again = Trainer(config, tmp_path / "run")
    with pytest.raises(ValueError, match="counterexamples of SHA-256"):
        again.load_checkpoint()


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"counterexample_weight": 1.0}, "counterexample_weight"),
        ({"counterexamples": "points.npz"}, "counterexample_weight"),
        ({"counterexamples": "points.npz", "counterexample_weight": -1.0}, "counterexample_weight"),
        ({"counterexample_batch": 0}, "counterexample_batch"),
    ],
)
def test_counterexample_settings_are_checked(overrides, field):
    with pytest.raises(ValueError, match=f"training option {field} must be"):
        small_config(**overrides)


def test_the_command_writes_the_file(rough_model, tmp_path, capsys):
    main(["air3d", "--model", str(rough_model.directory), "--samples", "200", "--dt", "0.05", "--every", "4",
          "--out", str(tmp_path / "found.npz")])  # fmt: skip
    assert "contradicted rollouts of 200 samples" in capsys.readouterr().out
    assert len(Counterexamples.load(tmp_path / "found.npz", rough_model.system)) > 0
