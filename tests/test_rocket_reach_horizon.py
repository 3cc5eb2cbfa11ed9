"""The rocket's reach horizon as a field (``reach_horizon``, issue 47): the model shipped until
2026-12-25, recorded before the field existed, loads as the 1 s model it is, and a shorter horizon trains, round-trips
through the model file and serves as the terminal model of a time-marched 1 s run."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.model.file_format import METADATA_FILE, load_terminal, save_model
from filters.model.network import ValueNetwork
from filters.training.cli import main as train_main
from safe_envs.scenarios import get_system
from safe_envs.systems import RocketLanding

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
#: the rocket model shipped until 2026-12-25, recorded before the field existed
BEFORE_THE_FIELD = REPO / "trained_models" / "candidates" / "rocket_landing_2026_12_24"
SHIPPED_VALUES = Path(__file__).parent / "data" / "rocket_shipped_values.npz"  # its V before the field
#: V passes through float32 matrix products, whose rounding differs between BLAS kernels (another CPU):
#: 10⁻⁵ holds that rounding and is far below what a changed horizon moves V by (τ scales the network's term)
VALUE_TOLERANCE = 1e-5


def test_a_model_recorded_before_the_field_loads_unchanged_with_the_same_values():
    vf = load_value_function(BEFORE_THE_FIELD)
    assert vf.system.reach_horizon == 1.0 and vf.system.horizon == 1.0
    recorded = json.loads((vf.directory / METADATA_FILE).read_text())["system"]["constants"]
    assert "reach_horizon" not in recorded  # read as the legacy value 1.0
    before = np.load(SHIPPED_VALUES)
    np.testing.assert_allclose(vf.value(before["s"], before["b"]), before["v"], rtol=0, atol=VALUE_TOLERANCE)
    at_tau = vf.value(before["s"], before["b"], horizon=before["tau"])
    np.testing.assert_allclose(at_tau, before["vt"], rtol=0, atol=VALUE_TOLERANCE)
    assert np.abs(before["vt"] - before["v"]).max() > 100 * VALUE_TOLERANCE  # the tolerance tells horizons apart


def test_reach_horizon_sets_the_horizon_and_the_model_file_round_trips_it(tmp_path):
    short = dataclasses.replace(get_system("rocket_landing"), reach_horizon=0.5)
    assert short.horizon == 0.5 and RocketLanding().horizon == 1.0
    assert short.describe()["constants"]["reach_horizon"] == 0.5
    torch.manual_seed(0)
    save_model(tmp_path / "t05", ValueNetwork(short, 16, 1), {"scenario": short.name, "system": short.describe()})
    # the code's 1 s rocket refuses it as a model of its own, naming the constant
    with pytest.raises(ValueError, match="reach_horizon"):
        load_value_function(tmp_path / "t05")
    # as a terminal model it is rebuilt at the horizon it records
    terminal = load_terminal(tmp_path / "t05", get_system("rocket_landing"))
    assert terminal.system.reach_horizon == 0.5 and terminal.system.horizon == 0.5
    # a model that records no reach_horizon is a 1 s terminal for a 2 s run
    longer = dataclasses.replace(get_system("rocket_landing"), reach_horizon=2.0)
    assert load_terminal(BEFORE_THE_FIELD, longer).system.horizon == 1.0


def test_the_marching_recipe_trains_and_loads(tmp_path):
    """Stage 1 at 0.5 s by ``--constant reach_horizon=0.5``, stage 2 at 1 s from it by
    ``--terminal-model``: the marched model loads with the code's 1 s rocket, and a fine-tuning
    run (the counterexample round's ``--init-from``) starts from it."""
    tiny = ["--steps", "4", "--batch-size", "64", "--hidden-width", "16", "--hidden-layers", "1", "--threads", "1"]
    stage1 = tmp_path / "t05"
    train_main(["rocket_landing", *tiny, "--constant", "reach_horizon=0.5", "--run-dir", str(stage1), "--no-progress"])
    recorded = json.loads((stage1 / "model" / METADATA_FILE).read_text())
    assert recorded["horizon"] == 0.5 and recorded["system"]["constants"]["reach_horizon"] == 0.5
    extra = ["--terminal-model", str(stage1 / "model"), "--run-dir", str(tmp_path / "t10"), "--no-progress"]
    train_main(["rocket_landing", *tiny, "--constant", "reach_horizon=1.0", *extra])
    marched = load_value_function(tmp_path / "t10" / "model")
    assert marched.system.horizon == 1.0 and marched.network.terminal.system.horizon == 0.5
    # up to 0.5 s the marched model answers by stage 1's V, bit for bit
    network = marched.network
    dtype = next(network.parameters()).dtype
    rng = np.random.default_rng(1)
    states = torch.as_tensor(rng.uniform(marched.system.state_low, marched.system.state_high, (50, 6)), dtype=dtype)
    pads, seam = torch.zeros((50, 1), dtype=dtype), torch.full((50,), 0.5, dtype=dtype)
    stage1_alone = load_terminal(stage1 / "model", get_system("rocket_landing")).to(dtype)
    with torch.no_grad():
        torch.testing.assert_close(network(states, seam, pads), stage1_alone(states, seam, pads), rtol=0, atol=0)
    # the counterexample round's start: the marched model fine-tuned, its terminal kept
    again = ["--init-from", str(tmp_path / "t10" / "model"), "--run-dir", str(tmp_path / "t10_ft")]
    train_main(["rocket_landing", *tiny, "--constant", "reach_horizon=1.0", *extra[:2], *again, "--no-progress"])
    assert load_value_function(tmp_path / "t10_ft" / "model").network.terminal.system.horizon == 0.5
