"""Counterexamples along falsified closed loops: the replay, the points, their bounds."""

import dataclasses

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.certificates import falsify_certified_starts
from filters.assurance.closed_loop_counterexamples import (
    collect_closed_loop_counterexamples,
    main,
    points_along,
    replay_states,
)
from filters.assurance.model_rollouts import model_play_step
from filters.assurance.outcome import ClosedLoopOutcome
from filters.assurance.search import SearchSettings
from filters.assurance.simulator import CLOSED_LOOP_QUERY
from filters.training import TrainConfig, Trainer, export_model
from filters.training.counterexample_points import Counterexamples

torch.set_num_threads(1)

HORIZON, DT, SEED = 0.6, 0.02, 5


@pytest.fixture(scope="module")
def rough_model(tmp_path_factory):
    """An Air3D network trained 20 steps, with a level of 0 taken as certified (in memory only):
    its filter keeps states it calls safe that the falsifier's evader still catches."""
    root = tmp_path_factory.mktemp("rough_closed_loop")
    config = TrainConfig("air3d", hidden_width=32, hidden_layers=2, steps=20, batch_size=256, checkpoint_minutes=60)
    trainer = Trainer(config, root / "run")
    vf = load_value_function(export_model(trainer, root / "model", trainer.train(progress=False)))
    vf.metadata["certification"] = {"level": 0.0}
    return vf


@pytest.fixture(scope="module")
def searched(rough_model):
    settings = SearchSettings(samples=8, rounds=2, segments=4, seed=SEED)
    result = falsify_certified_starts(rough_model, 60, 0.0, settings, horizon_s=HORIZON, dt=DT)
    failed = np.flatnonzero(result.failed)
    assert 3 <= len(failed) < 60, "the case must hold falsified and other loops"
    return result, failed


def test_a_replay_retraces_the_falsified_loop(rough_model, searched):
    """The replayed loop starts at the search's start and ends where the search's worst loop did:
    the lowest l along it is the outcome the search recorded."""
    result, failed = searched
    states, betas, times = replay_states(rough_model, result, failed, 0.0, SEED)
    steps = int(round(HORIZON / DT))
    np.testing.assert_allclose(times, rough_model.horizon)  # an avoid filter queries V at the model's horizon
    assert states.shape == (len(failed), steps + 1, 3) and betas.shape == (len(failed), steps, 1)
    np.testing.assert_allclose(states[:, 0], result.starts[failed])
    np.testing.assert_array_equal(betas, np.broadcast_to(result.params[failed][:, None], betas.shape))
    system = rough_model.system
    lowest = system.target(states.reshape(-1, 3), np.repeat(result.params[failed], steps + 1, axis=0))
    np.testing.assert_allclose(lowest.reshape(len(failed), -1).min(axis=1), result.outcome[failed], atol=1e-6)
    none, no_betas, no_times = replay_states(rough_model, result, np.array([], dtype=int), 0.0, SEED)
    assert none.shape == (0, steps + 1, 3) and no_betas.shape == (0, steps, 1) and no_times.shape == (steps,)
    points, loops = points_along(rough_model, none, no_betas, no_times, np.array([], dtype=int), 0.01, 5, (0.0, 1.0))
    assert len(points) == 0 and loops == 0 and points.state.shape == (0, 3)
    tampered = dataclasses.replace(result, outcome=result.outcome + 0.5)
    with pytest.raises(RuntimeError, match="replayed loop's outcome differs"):
        replay_states(rough_model, tampered, failed, 0.0, SEED)


def test_each_point_is_a_promise_its_own_play_breaks(rough_model, searched):
    """Every closed-loop point kept is one the model calls safe (V > 0 at its τ) from which its own
    play with β held is caught; its bound is that play's outcome, computed here afresh, and the
    points keep to the window of τ asked for."""
    result, failed = searched
    vf = rough_model
    states, betas, times = replay_states(vf, result, failed, 0.0, SEED)
    every, play_dt, window = 5, 0.01, (0.1, vf.horizon)
    points, loops = points_along(vf, states, betas, times, failed, play_dt, every, window)
    assert 1 <= loops <= len(failed) and len(points) > 0
    assert set(points.start) <= set(failed)
    assert np.all((points.tau > window[0]) & (points.tau <= window[1] + 1e-9))
    query = vf.with_options(**CLOSED_LOOP_QUERY)
    first = np.flatnonzero(np.r_[True, np.diff(points.tau) >= 0])  # a play's τ falls until the next begins
    assert len(first) >= loops
    for index in first[:6]:  # a play's first point is a state of the closed loop it started from
        row = int(np.flatnonzero(failed == points.start[index])[0])
        gaps = np.abs(states[row, :-1:every] - points.state[index]).max(axis=1)
        assert gaps.min() < 1e-6
        tau = float(points.tau[index])
        x = torch.as_tensor(points.state[index : index + 1], dtype=torch.float32)
        beta = torch.as_tensor(points.params[index : index + 1], dtype=torch.float32)
        value = query.value(points.state[index : index + 1], points.params[index : index + 1], horizon=tau)
        assert value[0] > 0.0, "the model called this point safe"
        outcome = ClosedLoopOutcome(vf.system)
        outcome.observe(x, beta)
        for j in range(int(round(tau / play_dt))):
            x = model_play_step(vf, x, beta, tau - j * play_dt, play_dt)
            outcome.observe(x, beta)
        assert float(outcome.lowest[0]) <= 0.0, "its own play is caught"
        np.testing.assert_allclose(points.bound[index], float(outcome.lowest[0]), atol=1e-5)


def test_collection_and_its_command_write_the_points_with_earlier_ones(rough_model, tmp_path, monkeypatch, capsys):
    settings = SearchSettings(samples=8, rounds=2, segments=4, seed=SEED)
    found = collect_closed_loop_counterexamples(
        rough_model, 60, SEED, horizon_s=HORIZON, dt=DT, play_dt=0.01, every=5, after=0.1, settings=settings
    )
    assert found.starts == 60 and found.falsified >= found.contradicted_loops >= 1
    assert found.filter_only_loops == found.falsified - found.contradicted_loops
    earlier = found.points.save(tmp_path / "earlier.npz")
    with pytest.raises(ValueError, match="no time-to-go is kept"):
        collect_closed_loop_counterexamples(rough_model, 10, SEED, after=0.5, below=0.4)
    module = "filters.assurance.closed_loop_counterexamples"
    monkeypatch.setattr(f"{module}.model_from_arguments", lambda parser, scenario, model: rough_model)
    out = tmp_path / "points.npz"
    main(["air3d", "--samples", "20", "--seed", "3", "--dt", "0.05", "--every", "4", "--after", "0.2",
          "--include", str(earlier), "--out", str(out)])  # fmt: skip
    written = Counterexamples.load(out, rough_model.system)
    assert len(written) >= len(found.points)
    np.testing.assert_array_equal(written.state[len(written) - len(found.points) :], found.points.state)
    assert "certified starts falsified" in capsys.readouterr().out
