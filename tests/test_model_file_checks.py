"""What the model file and the query checks accept: strict keys where the format fixes them, the
float32 rounding of a box edge, and the warnings a filter gives on what its model records."""

from __future__ import annotations

import importlib.util
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import safe_envs
from filters import SafetyFilterWrapper, load_value_function
from filters.model.file_format import NETWORK_KEYS, TubeGrowth, network_description
from filters.model.network import ValueNetwork
from filters.model.query_checks import edge_tolerance
from safe_envs.scenarios import get_system

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["air3d", "human_robot", "rocket_landing", "three_vehicle"]


def copy_model(tmp_path: Path, scenario: str, edit=None) -> Path:
    """A copy of a shipped model's folder, its JSON passed through ``edit``."""
    copy = tmp_path / f"{scenario}_copy"
    shutil.copytree(ROOT / "trained_models" / scenario, copy)
    if edit is not None:
        meta = json.loads((copy / "model.json").read_text())
        (copy / "model.json").write_text(json.dumps(edit(meta)))
    return copy


def without(meta: dict, *keys: str) -> dict:
    return {key: value for key, value in meta.items() if key not in keys}


def float32_steps(value: float, steps: int) -> np.float32:
    """``value`` in float32, moved ``steps`` float32 steps away from zero."""
    out = np.float32(value)
    for _ in range(steps):
        out = np.nextafter(out, np.float32(np.copysign(np.inf, value)))
    return out


# ----- strict keys -----------------------------------------------------------------------------
def test_an_unknown_network_key_is_refused_naming_the_key_the_section_the_file_and_the_allowed_keys(tmp_path):
    copy = copy_model(tmp_path, "air3d", lambda meta: {**meta, "network": {**meta["network"], "hidden_widht": 64}})
    with pytest.raises(ValueError, match="unknown key 'hidden_widht' in the 'network' section") as error:
        load_value_function(copy)
    message = str(error.value)
    assert str(copy / "model.json") in message
    assert all(key in message for key in NETWORK_KEYS)


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (lambda meta: {**meta, "network": {**meta["network"], "type": "mlp"}}, "network.type must be 'siren_exact_bc'"),
        (lambda meta: {**meta, "network": {**meta["network"], "input_dim": 7}}, "network.input_dim is 7"),
        (
            lambda meta: {**meta, "system": {**meta["system"], "drag": 0.1}},
            "unknown key 'drag' in the 'system' section",
        ),
        (
            lambda meta: {**meta, "system": {**meta["system"], "constants": {**meta["system"]["constants"], "g": 9}}},
            "unknown key 'g' in the 'system.constants' section",
        ),
        (lambda meta: {**meta, "certification": without(meta["certification"], "level")}, "certification.level"),
        (lambda meta: {**meta, "certification": {**meta["certification"], "level": "high"}}, "certification.level"),
        (
            lambda meta: {**meta, "closed_loop_certification": {**meta["closed_loop_certification"], "level": None}},
            "closed_loop_certification.level",
        ),
    ],
)
def test_other_malformed_sections_are_named(tmp_path, edit, names):
    with pytest.raises(ValueError, match=names):
        load_value_function(copy_model(tmp_path, "air3d", edit))


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_shipped_model_loads_under_the_strict_checks(scenario):
    assert load_value_function(scenario).scenario == scenario


def test_the_network_description_the_library_writes_uses_only_known_keys():
    network = ValueNetwork(get_system("human_robot"), hidden_width=8, hidden_layers=1, param_encoding="system")
    assert set(network_description(network)) == set(NETWORK_KEYS)


# ----- float32 at the box's edges --------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["air3d", "human_robot"])
def test_states_on_the_box_edge_in_float32_are_the_edge(scenario):
    """A state one float32 step beyond each bound passes and gives exactly the on-box query, one
    state (the per-step path) or many; V and ∇V alike."""
    vf = load_value_function(scenario)
    system = vf.system
    rng = np.random.default_rng(0)
    linear = [i for i in range(system.state_dim) if i not in system.periodic_dims]
    rows = []
    for i in linear:
        for bound in (system.state_low[i], system.state_high[i]):
            row = rng.uniform(0.5 * system.state_low, 0.5 * system.state_high).astype(np.float32)
            row[i] = float32_steps(bound, 1)
            rows.append(row)
    edge = np.array(rows, dtype=np.float32)
    on_box = np.clip(edge.astype(np.float64), system.state_low, system.state_high)
    assert np.any(edge.astype(np.float64) != on_box)  # the edge rows do lie beyond the box in float64
    beta = system.nominal_beta
    np.testing.assert_array_equal(vf.value(edge, beta), vf.value(on_box, beta))
    value, gradient = vf.value_and_gradient(edge, beta)
    expected = vf.value_and_gradient(on_box, beta)
    np.testing.assert_array_equal(value, expected[0])
    np.testing.assert_array_equal(gradient, expected[1])
    for row in range(len(edge)):
        assert vf.value(edge[row : row + 1], beta)[0] == vf.value(on_box[row : row + 1], beta)[0]
    assert vf.in_domain(edge).all()


@pytest.mark.parametrize("scenario", ["air3d", "human_robot"])
def test_beta_and_tau_on_their_edges_in_float32_are_the_edge(scenario):
    vf = load_value_function(scenario)
    system = vf.system
    state = np.zeros((1, system.state_dim))
    high = np.array([float32_steps(b, 1) for b in system.beta_high], dtype=np.float32)
    assert vf.value(state, high)[0] == vf.value(state, system.beta_high)[0]
    assert (
        vf.value(np.repeat(state, 3, axis=0), high).tolist()
        == vf.value(np.repeat(state, 3, axis=0), system.beta_high).tolist()
    )
    tau = float(float32_steps(vf.horizon, 1))
    assert tau > vf.horizon
    beta = system.nominal_beta
    assert vf.value(state, beta, horizon=tau)[0] == vf.value(state, beta)[0]
    taus = np.array([tau, -float(np.spacing(np.float32(vf.horizon)))])  # one past T, one below 0
    np.testing.assert_array_equal(
        vf.value(np.repeat(state, 2, axis=0), beta, horizon=taus),
        vf.value(np.repeat(state, 2, axis=0), beta, horizon=np.array([vf.horizon, 0.0])),
    )


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "three_vehicle"])
def test_values_a_few_float32_steps_beyond_the_tolerance_are_still_refused(scenario):
    vf = load_value_function(scenario)
    system = vf.system
    i = next(i for i in range(system.state_dim) if i not in system.periodic_dims)
    bound = float(system.state_high[i])
    beyond = float32_steps(bound, 3)
    assert beyond - bound > edge_tolerance(bound)  # the tolerance is two steps
    states = np.zeros((2, system.state_dim), dtype=np.float32)
    states[:, i] = beyond
    for batch in (states[:1], states):
        with pytest.raises(ValueError, match=f"state {system.state_names[i]}=.* is outside the trained box"):
            vf.value(batch, system.nominal_beta)
    clamped = vf.with_options(outside_states="clamp").value(states, system.nominal_beta)
    np.testing.assert_array_equal(
        clamped, vf.value(np.clip(states, system.state_low, system.state_high), system.nominal_beta)
    )
    j = int(np.argmax(system.beta_high != 0))
    beta = np.array(system.nominal_beta, dtype=np.float32)
    beta[j] = float32_steps(system.beta_high[j], 3)
    with pytest.raises(ValueError, match=f"parameter {system.beta_names[j]}=.* is outside the trained range"):
        vf.value(np.zeros((1, system.state_dim)), beta)
    with pytest.raises(ValueError, match="horizon .* is outside the trained range"):
        vf.value(np.zeros((1, system.state_dim)), system.nominal_beta, horizon=float(float32_steps(vf.horizon, 3)))
    with pytest.raises(ValueError, match="horizon .* is outside the trained range"):
        vf.value(
            np.zeros((1, system.state_dim)),
            system.nominal_beta,
            horizon=-3 * float(np.spacing(np.float32(vf.horizon))),
        )


# ----- the warnings a filter gives on what its model records ----------------------------------
def filter_warnings(env, vf, **options) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SafetyFilterWrapper(env, vf, **options)
    return [str(w.message) for w in caught if issubclass(w.category, UserWarning)]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_a_filter_on_a_shipped_certified_model_does_not_warn(scenario):
    vf = load_value_function(scenario)
    spec = safe_envs.get_scenario(scenario)
    assert filter_warnings(spec.make_env(vf), vf) == []
    long_episodes = filter_warnings(spec.make_env(vf, max_time=8.0), vf)
    if scenario == "three_vehicle":
        # its 2 s tube's record still reads as growing (by three standard errors, at 0.08 % of the box per
        # 0.1 s) and its closed-loop certificate covers 4 s episodes: 8 s ones are told so, once
        assert len(long_episodes) == 1 and "outlast the horizon T = 2 s" in long_episodes[0]
    else:
        assert long_episodes == []  # a converged tube, or no tube record: nothing to warn about


def test_a_filter_on_a_model_without_a_certificate_warns_once_saying_what_to_do(tmp_path):
    copy = copy_model(tmp_path, "air3d", lambda meta: without(meta, "certification"))
    vf = load_value_function(copy)
    spec = safe_envs.get_scenario("air3d")
    caught = filter_warnings(spec.make_env(vf), vf)
    assert len(caught) == 1
    message = caught[0]
    assert "no certification record" in message and "threshold of 0.001" in message
    assert "RMS |V − V_grid| of 0.00997" in message  # the grid agreement the model records
    assert f"python -m filters.assurance.verify air3d --model {copy} --certify --write" in message
    assert "raise the threshold" in message
    assert filter_warnings(spec.make_env(vf), vf) == []  # once per model


def test_an_uncertified_model_warns_only_below_its_recorded_error(tmp_path):
    copy = copy_model(tmp_path, "air3d", lambda meta: without(meta, "certification"))
    vf = load_value_function(copy)
    env = safe_envs.get_scenario("air3d").make_env(vf)
    assert filter_warnings(env, vf, threshold=0.02) == []  # above the RMS error of 0.00997
    assert len(filter_warnings(env, vf, threshold=0.005)) == 1


def test_an_uncertified_model_that_records_no_error_warns_at_any_threshold(tmp_path):
    copy = copy_model(tmp_path, "rocket_landing", lambda meta: without(meta, "certification"))
    vf = load_value_function(copy)
    caught = filter_warnings(safe_envs.get_scenario("rocket_landing").make_env(vf), vf, threshold=5.0)
    assert len(caught) == 1 and "nothing the model records bounds its error" in caught[0]


def tube_convergence_benchmark():
    spec = importlib.util.spec_from_file_location("tube_convergence", ROOT / "benchmarks" / "tube_convergence.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_episodes_that_outlast_a_growing_tube_warn_once_the_growth_is_recorded(tmp_path, capsys):
    copies = {name: copy_model(tmp_path, name) for name in ("air3d", "three_vehicle")}
    # 40,000 samples: enough to tell the 2 s three-vehicle tube's last growth (≈ 0.07 % of the box) from noise
    tube_convergence_benchmark().main(["--model", *map(str, copies.values()), "--samples", "40000", "--write"])
    assert capsys.readouterr().out.count("wrote validation.tube_convergence") == 2
    growth = {name: TubeGrowth.recorded(json.loads((path / "model.json").read_text())) for name, path in copies.items()}
    assert growth["three_vehicle"].still_grows and not growth["air3d"].still_grows
    record = json.loads((copies["three_vehicle"] / "model.json").read_text())["validation"]
    assert {"residual", "rollouts", "tube_convergence"} <= set(record)  # merged, nothing lost
    vehicles = load_value_function(copies["three_vehicle"])
    spec = safe_envs.get_scenario("three_vehicle")
    # 4 s episodes: the closed-loop certificate covers them at the default threshold
    assert filter_warnings(spec.make_env(vehicles), vehicles) == []
    caught = filter_warnings(spec.make_env(vehicles, max_time=8.0), vehicles)
    assert len(caught) == 1
    assert "episodes of 8 s outlast the horizon T = 2 s" in caught[0] and "still grows at T" in caught[0]
    assert filter_warnings(spec.make_env(vehicles, max_time=8.0), vehicles) == []  # once
    air3d = load_value_function(copies["air3d"])  # converged: episodes may be long
    assert filter_warnings(safe_envs.get_scenario("air3d").make_env(air3d, max_time=8.0), air3d) == []
