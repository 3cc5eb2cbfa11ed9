"""The layering and the one-place rules: no import cycles, the simulator never imports the learner,
one safety convention, and models bound to the constants of their code."""

from __future__ import annotations

import ast
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import safe_envs
from filters import load_value_function
from filters.guard.convention import safety_convention

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safe_envs", "filters")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Every import (top-level or inside functions) between the package's modules."""
    modules = {module_name(path): path for package in PACKAGES for path in (ROOT / package).rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            for target in targets:
                if target in modules and target != name:
                    graph[name].add(target)
    return graph


def test_there_are_no_import_cycles_between_the_modules():
    graph = import_graph()
    # a package's __init__ re-exporting its submodules is no cycle of responsibilities
    edges = {a: {b for b in bs if not (a.endswith(("__init__",)) or b.startswith(a + "."))} for a, bs in graph.items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for child in edges[node]:
            if state.get(child) == 1:
                cycle.extend(path[path.index(child) :] + [child] if child in path else [node, child])
                return True
            if state.get(child) is None and visit(child, [*path, child]):
                return True
        state[node] = 2
        return False

    for start in sorted(edges):
        if state.get(start) is None and visit(start, [start]):
            break
    assert not cycle, f"import cycle: {' -> '.join(cycle)}"


def test_the_simulator_never_imports_the_learner():
    graph = import_graph()
    offending = {
        a: sorted(b for b in bs if b.startswith("filters")) for a, bs in graph.items() if a.startswith("safe_envs")
    }
    assert not any(offending.values()), offending
    script = (
        "import sys, numpy as np, gymnasium as gym, safe_envs\n"
        "for name in safe_envs.scenario_names():\n"
        "    env = gym.make(safe_envs.get_scenario(name).env_id, render_mode='rgb_array')\n"
        "    env.reset(seed=0); env.step(env.action_space.sample()); env.render(); env.close()\n"
        "assert not [m for m in sys.modules if m.split('.')[0] == 'filters'], 'filters was imported'\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env={"SDL_VIDEODRIVER": "dummy"}
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_every_shipped_scenario_is_registered_with_a_demo_and_a_training_recipe(scenario):
    spec = safe_envs.get_scenario(scenario)
    assert spec.make_system().name == scenario
    assert spec.env_id in __import__("gymnasium").registry
    assert spec.demo is not None and callable(spec.load_demo())
    assert spec.train_defaults["steps"] > 0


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


def test_every_constant_of_every_system_is_recorded(tmp_path):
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


def test_one_convention_gives_the_human_robot_margin_its_sign_offset_and_reaction_margin():
    """The robot keeps *out* of the human's reach tube: V − 0.3 m must exceed the default margin
    plus the env's 0.225 m reaction margin."""
    vf = load_value_function("human_robot")
    env = safe_envs.get_scenario("human_robot").make_env(vf).unwrapped
    convention = safety_convention(vf, env)
    assert convention.sign == 1.0 and convention.offset == pytest.approx(0.3)
    assert convention.threshold == pytest.approx(1e-3 + 0.225)
    # the model alone is a reach problem: its own verdicts ("reachable") sit on the other side
    assert safety_convention(vf).sign == -1.0
    env.reset(seed=0, options={"robot": (0.0, -1.6, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    _, margin = convention.query(vf, [env])
    assert margin[0] > convention.threshold  # 2.3 m apart: safe


def test_started_safe_follows_the_env_convention_for_human_robot():
    """The old statistics used the model's reach sign and ignored the offset: far meant unsafe."""
    from filters.rl.train_agent import make_env

    vf = load_value_function("human_robot")
    env = make_env("human_robot", "adaptive", vf)
    stats = env.env
    env.reset(seed=0, options={"robot": (1.8, -1.8, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    assert stats.started_safe is True, "a robot 3.9 m from the human starts safe"
    env.reset(seed=0, options={"robot": (-1.2, 0.0, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    assert stats.started_safe is False, "a robot 0.4 m ahead of a walking human starts inside its tube"


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_rendering_survives_another_envs_close_and_reopens_after_close(scenario):
    """pygame's state is global: an env's cached fonts and screens must outlive another env's close()."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env_id = safe_envs.get_scenario(scenario).env_id
    env, other = gym.make(env_id, render_mode="rgb_array"), gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    other.reset(seed=0)
    first = env.render()
    other.render()
    other.close()  # pygame.quit() for everyone
    np.testing.assert_array_equal(env.render(), first)
    check_env(env.unwrapped, skip_render_check=False)  # closes the env, as gymnasium's checker does
    assert env.render().shape == first.shape
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        gym.make(env_id, render_mode="bogus")
