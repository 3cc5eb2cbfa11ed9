"""Agreement between a learned value function and a grid solver's ground truth.

    python -m filters.assurance.grid_agreement air3d [--grid 121 121 64] [--betas ...] [--cache DIR] [--write]
    python -m filters.assurance.grid_agreement human_robot [--grid 201] [--finer 401] [--write]
    python -m filters.assurance.grid_agreement human_robot --random-cases 20 [--seed 0] [--grid 301]
    python -m filters.assurance.grid_agreement SCENARIO ... --backend ray [--address auto] [--workers N]

The grid solves run on a backend (:func:`filters.assurance.grid_solver.solve_brt_cases`; ``--backend
ray``: one Ray task per case, :mod:`filters.assurance.backend`); the comparisons with the model run
in the driver, so every backend prints the same tables, and only the driver writes the model's JSON
(``validation.grid``, where the model cards read it).

**air3d** (:func:`air3d_grid_agreement`): IoU (band |V_grid| < 1e-3 left out), false-safe /
false-unsafe fractions and MSE of V at τ = T on x1, x2 ∈ [−1, 1], per β, the grid solved on
[−1.5, 1.5]² (the tube reaches in from beyond the edge of [−1, 1]²). ``--write`` also stores the
grid's slices at x3 = π/2 beside the JSON (``grid_slices.npz``, for the BRT-slice figure).
``--cache DIR`` keeps the solves (each takes minutes on a 2-core CPU) and reads them back.

**human_robot** (:func:`human_robot_grid_agreement`): the FRT's ground truth is cheap, for fixed
(human position, belief) a 2D reachability problem. Compares the tube {V < 0} at τ = T (and at
the filter's 1 s look-ahead) on the workspace [−2, 2]², solved on [−2.5, 2.5]² (``--grid 501``
gives the 0.01 m truth, slower). A second table says where the model and the truth disagree
(:func:`frt_disagreement_locations`). At τ = T it also reports how often the model's optimal
heading agrees with the grid's near the tube's boundary (:func:`control_agreement`).
``false_safe`` here is the share of the true tube the model calls unreachable. The grid itself
is checked with something it did not compute: sampled human paths
(:func:`filters.assurance.human_paths.sample_human_paths`, :class:`~filters.assurance.human_paths.Switched`
steering, Euler at 2 ms); every point they visit by τ is reachable, and ``grid_misses`` /
``model_misses`` are the shares of those points that the grid / the model calls unreachable
(V > 0). ``--finer`` (2·grid − 1) also solves every case at half the spacing and reports the
coarse grid and the model against it (whether the truth is finer than the error). The nine cases
of :data:`HUMAN_ROBOT_CASES` are the ones the training recipes were tuned against;
``--random-cases N`` replaces them by N held-out ones (:func:`human_robot_random_cases`) and
reports the worst case of each metric as well.
"""

# The docstring above is the command's --help. The comparisons shared by both scenarios lie in
# filters.assurance.grid_comparison, the Air3D check in filters.assurance.air3d_agreement, the
# human-robot one in filters.assurance.human_robot_agreement; this module is the command, and every
# public name of the three imports from here too.

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from filters.assurance.air3d_agreement import (
    AIR3D_BETAS,
    AIR3D_COLUMNS,
    AIR3D_SLICE_HEADING,
    AIR3D_SOLVE_BOX,
    air3d_grid_agreement,
    air3d_grid_record,
    write_air3d_grid_slices,
)
from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.backend import add_backend_arguments, backend_from_arguments
from filters.assurance.grid_comparison import (
    compare_sets,
    compare_with_grid,
    control_agreement,
    crop_mask,
    format_table,
    grid_gradient,
    values_on_grid,
)
from filters.assurance.human_robot_agreement import (
    HARD_BELIEFS,
    HUMAN_ROBOT_CASES,
    HUMAN_ROBOT_COLUMNS,
    HUMAN_ROBOT_SOLVE_HIGH,
    HUMAN_ROBOT_SOLVE_LOW,
    HUMAN_ROBOT_TIMES,
    NEAR_GOAL,
    REACHABLE_DT,
    REACHABLE_PATHS,
    HumanRobotAgreement,
    frt_disagreement_locations,
    human_robot_grid_agreement,
    human_robot_grid_record,
    human_robot_random_cases,
    human_robot_report,
    sampled_reachable_points,
)
from filters.model.value_function import update_metadata

__all__ = [
    "AIR3D_BETAS",
    "AIR3D_COLUMNS",
    "AIR3D_SLICE_HEADING",
    "AIR3D_SOLVE_BOX",
    "HARD_BELIEFS",
    "HUMAN_ROBOT_CASES",
    "HUMAN_ROBOT_COLUMNS",
    "HUMAN_ROBOT_SOLVE_HIGH",
    "HUMAN_ROBOT_SOLVE_LOW",
    "HUMAN_ROBOT_TIMES",
    "NEAR_GOAL",
    "REACHABLE_DT",
    "REACHABLE_PATHS",
    "HumanRobotAgreement",
    "air3d_grid_agreement",
    "air3d_grid_record",
    "compare_sets",
    "compare_with_grid",
    "control_agreement",
    "crop_mask",
    "format_table",
    "frt_disagreement_locations",
    "grid_gradient",
    "human_robot_grid_agreement",
    "human_robot_grid_record",
    "human_robot_random_cases",
    "human_robot_report",
    "main",
    "sampled_reachable_points",
    "values_on_grid",
    "write_air3d_grid_slices",
]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m filters.assurance.grid_agreement",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    scenarios = parser.add_subparsers(dest="scenario", required=True, metavar="{air3d,human_robot}")
    described = {"description": __doc__, "formatter_class": argparse.RawDescriptionHelpFormatter}
    air3d = scenarios.add_parser("air3d", help="the Air3D model, per β", **described)
    air3d.add_argument("--grid", type=int, nargs=3, default=(121, 121, 64))
    air3d.add_argument(
        "--betas", type=float, nargs="+", default=AIR3D_BETAS, help="β values (default: the five of the stored table)"
    )
    air3d.add_argument("--cache", default=None, help="a folder that keeps the grid solves (default: none)")
    human = scenarios.add_parser(
        "human_robot", help="the human-robot FRT model, per (human position, belief)", **described
    )
    human.add_argument("--grid", type=int, default=201)
    human.add_argument(
        "--finer",
        type=int,
        default=None,
        help="also solve at this resolution (2·grid − 1, e.g. 1001) and report how far the truth itself moves",
    )
    human.add_argument("--random-cases", type=int, default=0, help="N held-out random cases instead of the nine")
    human.add_argument("--seed", type=int, default=0, help="seed of --random-cases")
    for sub in (air3d, human):
        sub.add_argument("--model", default=None, help=MODEL_HELP)
        sub.add_argument("--write", action="store_true", help="store the table in the model's JSON (validation.grid)")
        add_backend_arguments(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.scenario == "human_robot":
        if args.random_cases < 0:
            parser.error(f"--random-cases must be ≥ 0, got {args.random_cases}")
        if args.random_cases and args.write:
            parser.error("--write stores the nine fixed cases; run --random-cases without it")
        if args.finer is not None and args.finer != 2 * args.grid - 1:
            parser.error(
                f"--finer must be 2·grid − 1 = {2 * args.grid - 1}, so that its every other point is the grid's"
            )
    backend = backend_from_arguments(parser, args)
    vf = model_from_arguments(parser, args.scenario, args.model)
    if args.scenario == "air3d":
        start = time.perf_counter()
        with backend:
            rows, solutions = air3d_grid_agreement(
                vf, tuple(args.grid), betas=tuple(args.betas), cache_dir=args.cache, backend=backend, desc="grid solves"
            )
        print(
            f"Air3D model vs hj_reachability grid {tuple(args.grid)} on [-1.5, 1.5]^2, compared on [-1, 1]^2, tau = T"
        )
        print(format_table(rows, AIR3D_COLUMNS))
        print(f"({time.perf_counter() - start:.0f} s)")
        if args.write:
            update_metadata(
                vf.directory, merge=("validation",), validation={"grid": air3d_grid_record(rows, args.grid)}
            )
            slices = write_air3d_grid_slices(vf.directory, solutions)
            print(f"stored in {vf.directory}/model.json and {slices}")
        return
    cases = human_robot_random_cases(args.random_cases, args.seed) if args.random_cases else HUMAN_ROBOT_CASES
    with backend:
        agreement = human_robot_grid_agreement(vf, cases, args.grid, args.finer, backend=backend)
    print(human_robot_report(agreement, args.grid, args.finer, held_out=bool(args.random_cases)))
    if args.write:
        record = human_robot_grid_record(agreement.rows, args.grid)
        update_metadata(vf.directory, merge=("validation",), validation={"grid": record})
        print(f"stored in {vf.directory}/model.json")


if __name__ == "__main__":
    main()
