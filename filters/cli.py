"""What the command lines share: ``--plugin MODULE`` imports a user's module before the scenario
choices are read, so that scenarios it registers (``safe_envs.register_scenario``) are offered.

A plugin is a module name (``my_package.my_scenario``) or the path of a Python file
(``./my_scenario.py``); a file is imported under its stem as module name, once per process.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType


def is_plugin_file(plugin: str) -> bool:
    """Whether ``plugin`` names a Python file (it ends in ``.py``) rather than a module."""
    return plugin.endswith(".py")


def import_plugin(plugin: str) -> ModuleType:
    """Import a plugin given as a module name or as the path of a ``.py`` file.

    A file is imported under its stem (``my_scenario.py`` → ``my_scenario``); importing the same
    file again returns the module already imported, so that its scenarios register once.
    Raises ImportError naming the plugin when it cannot be imported.
    """
    if not is_plugin_file(plugin):
        return importlib.import_module(plugin)
    path = Path(plugin).expanduser().resolve()
    if not path.is_file():
        raise ImportError(f"no such file: {path}")
    name = path.stem
    loaded = sys.modules.get(name)
    if loaded is not None and getattr(loaded, "__file__", None) and Path(loaded.__file__).resolve() == path:
        return loaded
    if loaded is not None:
        raise ImportError(f"a module named {name!r} is already imported from elsewhere; rename the file")
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path} as a module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def load_plugins(argv: list[str] | None) -> list[str]:
    """Import every ``--plugin`` named in ``argv`` (the process's arguments if None); return them,
    files as absolute paths (so that workers started elsewhere import the same file)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--plugin", action="append", default=[])
    known, _ = pre.parse_known_args(argv)
    plugins = [str(Path(item).expanduser().resolve()) if is_plugin_file(item) else item for item in known.plugin]
    for plugin in plugins:
        try:
            import_plugin(plugin)
        except ImportError as error:
            raise SystemExit(f"--plugin {plugin}: cannot import it ({error})") from error
    return plugins


def add_plugin_argument(parser: argparse.ArgumentParser) -> None:
    """Document ``--plugin`` in a parser (it is acted on by :func:`load_plugins` before parsing)."""
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE_OR_FILE",
        help="import a module (a.b) or a Python file (path/to/x.py) first, e.g. one that registers a scenario"
        " of its own (repeatable)",
    )
