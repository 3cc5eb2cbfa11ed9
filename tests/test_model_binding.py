"""A model is bound to the code that made it: the system constants it was trained with, all of
them recorded, and the hash of its weights."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

import safe_envs
from filters import load_value_function

ROOT = Path(__file__).resolve().parents[1]


def test_loading_refuses_a_model_trained_with_other_constants_and_names_the_constant(monkeypatch):
    spec = safe_envs.get_scenario("air3d")
    system_class = spec.system
    patched = dataclasses.replace(spec, system=lambda: system_class(base_turn_rate=3.0))
    monkeypatch.setitem(safe_envs.scenarios._REGISTRY, "air3d", patched)
    with pytest.raises(ValueError, match="base_turn_rate=4.0, the code has 3.0"):
        load_value_function("air3d")
    three = safe_envs.get_scenario("three_vehicle")
    vehicle_class = three.system
    patched = dataclasses.replace(three, system=lambda: vehicle_class(radius_slope=0.25))
    monkeypatch.setitem(safe_envs.scenarios._REGISTRY, "three_vehicle", patched)
    with pytest.raises(ValueError, match="radius_slope"):
        load_value_function("three_vehicle")


def test_every_constant_of_every_system_is_recorded():
    for name in safe_envs.scenario_names():
        system = safe_envs.get_system(name)
        recorded = system.describe()["constants"]
        assert set(recorded) == {field.name for field in dataclasses.fields(system)}
        assert json.loads(json.dumps(recorded)) == recorded  # JSON-ready, compares after a round trip


def test_a_model_json_without_weights_hash_warns(tmp_path):
    copy = tmp_path / "air3d"
    shutil.copytree(ROOT / "trained_models" / "air3d", copy)
    meta = json.loads((copy / "model.json").read_text())
    meta.pop("weights_sha256")
    (copy / "model.json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="weights_sha256"):
        load_value_function(copy)
