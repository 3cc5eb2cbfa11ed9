"""``python -m filters.demos SCENARIO``: run a registered scenario's demo with its shipped model."""

from __future__ import annotations

import argparse
from pathlib import Path

import safe_envs  # noqa: F401  (registers the scenarios)
from filters.cli import add_plugin_argument, load_plugins
from filters.demos import __doc__ as DEMOS_DOC
from filters.model.value_function import load_value_function
from safe_envs.envs.human_robot_walker import WALKERS
from safe_envs.scenarios import get_scenario, scenario_names


def main(argv: list[str] | None = None) -> None:
    load_plugins(argv)
    with_demo = [name for name in scenario_names() if get_scenario(name).demo is not None]
    parser = argparse.ArgumentParser(
        prog="python -m filters.demos", description=DEMOS_DOC, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scenario", help=f"one of {', '.join(with_demo)}")
    add_plugin_argument(parser)
    parser.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    parser.add_argument("--out", default=None, help="figure to write (default: the scenario's)")
    parser.add_argument("--seeds", type=int, default=40, help="human walks of the human_robot demo")
    parser.add_argument(
        "--walker",
        default=None,
        choices=[name for name in WALKERS if name not in (None, "external")],
        help="how the human_robot demo's human walks (default: round the obstacle to its goal)",
    )
    args = parser.parse_args(argv)
    if args.scenario not in with_demo:
        if args.scenario in scenario_names():
            parser.error(f"scenario {args.scenario!r} has no demo (scenarios with one: {', '.join(with_demo)})")
        parser.error(
            f"unknown scenario {args.scenario!r} (with a demo: {', '.join(with_demo)}; a plugin's with --plugin)"
        )
    if args.walker is not None and args.scenario != "human_robot":
        parser.error("--walker is for the human_robot demo")
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    spec = get_scenario(args.scenario)
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    out = Path(args.out or spec.demo_figure or f"figures/{args.scenario}_demo.png")
    walker = {} if args.walker is None else {"walker": args.walker}
    spec.load_demo()(vf, out, seeds=args.seeds, **walker)
    print(f"figure written to {out}")


if __name__ == "__main__":
    main()
