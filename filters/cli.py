"""What the command lines share: ``--plugin MODULE`` imports a user's module before the scenario
choices are read, so that scenarios it registers (``safe_envs.register_scenario``) are offered."""

from __future__ import annotations

import argparse
import importlib


def load_plugins(argv: list[str] | None) -> list[str]:
    """Import every ``--plugin MODULE`` named in ``argv`` (the process's arguments if None)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--plugin", action="append", default=[])
    known, _ = pre.parse_known_args(argv)
    for module in known.plugin:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise SystemExit(f"--plugin {module}: cannot import it ({error})") from error
    return known.plugin


def add_plugin_argument(parser: argparse.ArgumentParser) -> None:
    """Document ``--plugin`` in a parser (it is acted on by :func:`load_plugins` before parsing)."""
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE first, e.g. one that registers a scenario of its own (repeatable)",
    )
