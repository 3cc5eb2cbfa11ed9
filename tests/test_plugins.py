"""A user's own scenario: ``--plugin`` takes a module name or a Python file, a scenario without a
demo says so, and a game's named opponents give clear errors."""

from __future__ import annotations

import sys

import pytest

import safe_envs
from filters.cli import import_plugin, load_plugins
from filters.demos.__main__ import main as demo_main

PLUGIN_SOURCE = """
import dataclasses
import safe_envs

AIR3D = safe_envs.get_scenario("air3d")


def system():
    renamed = AIR3D.make_system()
    renamed.name = "{name}"
    return renamed


safe_envs.register_scenario(dataclasses.replace(AIR3D, name="{name}", system=system, demo=None))
"""


@pytest.fixture
def plugin_file(tmp_path):
    """A plugin file that registers a copy of Air3D without a demo; unregistered afterwards."""
    name = f"plugin_scenario_{tmp_path.name}".replace("-", "_")
    path = tmp_path / f"{name}.py"
    path.write_text(PLUGIN_SOURCE.format(name=name))
    yield path, name
    if name in safe_envs.scenario_names():
        safe_envs.unregister_scenario(name)
    sys.modules.pop(name, None)


def test_a_plugin_file_is_imported_once_under_its_stem(plugin_file, monkeypatch, tmp_path):
    path, name = plugin_file
    monkeypatch.chdir(tmp_path)
    assert load_plugins(["--plugin", f"./{path.name}", "air3d"]) == [str(path.resolve())]
    assert name in safe_envs.scenario_names()
    module = sys.modules[name]
    # a second import (another command line, a Ray worker's) finds the module: no second registration
    assert import_plugin(str(path)) is module


def test_a_missing_plugin_file_or_module_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no_such_plugin.py: cannot import it"):
        load_plugins(["--plugin", str(tmp_path / "no_such_plugin.py")])
    with pytest.raises(SystemExit, match="--plugin no_such_module_here: cannot import it"):
        load_plugins(["--plugin", "no_such_module_here"])


def test_the_demo_of_a_scenario_without_one_says_it_has_none(plugin_file, capsys):
    path, name = plugin_file
    with pytest.raises(SystemExit):
        demo_main([name, "--plugin", str(path)])
    assert f"scenario {name!r} has no demo" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        demo_main(["no_such_scenario"])
    assert "unknown scenario 'no_such_scenario'" in capsys.readouterr().err


def test_a_game_without_a_pure_pursuit_opponent_says_worst_case_needs_one():
    """The guide's game recipe: ``_make_opponent`` with a user's named opponents. ``"worst_case"``
    hands over to the ``"pure_pursuit"`` entry outside the model's box; without one the error says
    so (it was ``KeyError('pure_pursuit')``)."""
    from filters import load_value_function
    from safe_envs.envs.air3d import ParamAir3DEnv
    from safe_envs.envs.air3d_opponents import Air3DRandomPursuer

    env, value_function = ParamAir3DEnv(), load_value_function("air3d")
    with pytest.raises(ValueError, match=r"'pure_pursuit' opponent .* \(its opponents: \['random'\]\)"):
        env._make_opponent("worst_case", value_function, {"random": Air3DRandomPursuer})
    with pytest.raises(ValueError, match=r"unknown pursuer 'pure_pursuit'; expected one of \['worst_case', 'random'\]"):
        env._make_opponent(None, None, {"random": Air3DRandomPursuer})
    assert isinstance(env._make_opponent("random", None, {"random": Air3DRandomPursuer}), Air3DRandomPursuer)
