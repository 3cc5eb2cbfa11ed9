"""The training command line: ``python train_filter.py SCENARIO [options]`` (or ``python -m filters.training``).

Runs keep their checkpoint and ``losses.csv`` in ``RUN_DIR`` (default ``runs/SCENARIO``) and write
the model to ``--out`` (default ``RUN_DIR/model``); a folder that already holds a ``model.json``
(such as a shipped model in ``trained_models/``) is only written with ``--overwrite``.
``--resume`` continues the checkpoint's run exactly as it was configured: it refuses another
scenario and any option that would change the training (only the device, threads, progress bar
and output paths may differ).

Under ``torchrun --standalone --nproc_per_node=K train_filter.py SCENARIO …`` the K processes train
one run data-parallel (:mod:`filters.training.distributed`): ``--batch-size`` is the global batch,
rank 0 writes the run folder and the model, and ``--resume`` needs the same K.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from filters.cli import add_plugin_argument, load_plugins
from filters.model.file_format import METADATA_FILE
from filters.training.checkpoint import CHECKPOINT_FILE, changed_training_fields, read_checkpoint
from filters.training.distributed import Replicas, join_process_group
from filters.training.export import export_model
from filters.training.settings import RESUME_MAY_SET, TrainConfig, default_config, unknown_fields
from filters.training.trainer import Trainer
from safe_envs.scenarios import scenario_names

# Command-line options that set TrainConfig fields of the same name (dashes for underscores).
CLI_FIELDS = (
    "steps",
    "batch_size",
    "hidden_width",
    "hidden_layers",
    "learning_rate",
    "seed",
    "device",
    "threads",
    "init_from",
    "terminal_model",
)


def build_parser() -> argparse.ArgumentParser:
    """The parser of the training options (the scenario choices include those of loaded plugins)."""
    parser = argparse.ArgumentParser(
        description="Train a parameter-conditioned value function (DeepReach).",
        epilog=(
            "The checkpoint and losses.csv go to RUN_DIR, the model to OUT (default RUN_DIR/model); "
            f"a folder that already holds a {METADATA_FILE}, such as a shipped model in trained_models/, "
            "is only written with --overwrite. --resume continues the run in RUN_DIR as its checkpoint "
            "configured it: the scenario must match, and of the options only --device, --threads, "
            "--no-progress, --run-dir, --out and --overwrite may differ from the checkpoint's, and "
            "--terminal-model (or a --config's counterexamples) may name the same file in another place. "
            "Under torchrun (torchrun --standalone --nproc_per_node=K train_filter.py SCENARIO ...) the K "
            "processes train data-parallel: gloo on the CPU, nccl with --device cuda (one GPU per process); "
            "--batch-size is the global batch; rank 0 writes RUN_DIR and OUT; --resume needs the same K."
        ),
    )
    parser.add_argument("scenario", choices=scenario_names())
    add_plugin_argument(parser)
    parser.add_argument("--config", help="JSON file of TrainConfig fields")
    parser.add_argument("--steps", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--hidden-width", type=int)
    parser.add_argument("--hidden-layers", type=int)
    parser.add_argument("--learning-rate", type=float)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--device", choices=["cpu", "cuda"])
    parser.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads (default 0: all cores this process may use but one, at least one; "
        "a core left to the rest of the machine keeps the rate when it is busy)",
    )
    parser.add_argument(
        "--terminal-model",
        metavar="MODEL_DIR",
        help=(
            "time-marching: continue this model (same scenario, a shorter horizon T1) past its horizon, "
            "with its V(x, T1) as the boundary value; set the run's horizon T by --constant (e.g. "
            "tube_horizon=2.0); the model records the terminal by path and weights' hash"
        ),
    )
    parser.add_argument(
        "--init-from",
        metavar="MODEL_DIR",
        help=(
            "start from this model's weights (same scenario, constants and network shape, or a wider "
            "--hidden-width, which grows the model into the same V), e.g. to fine-tune it"
        ),
    )
    parser.add_argument(
        "--constant",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a system constant in place of the code's default (VALUE is JSON), e.g. ground_avoidance=true",
    )
    parser.add_argument("--run-dir", help="checkpoints and losses.csv (default: runs/SCENARIO)")
    parser.add_argument("--out", help="model folder to write (default: RUN_DIR/model)")
    parser.add_argument("--overwrite", action="store_true", help=f"replace a model ({METADATA_FILE}) already in OUT")
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.pt")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def _options_from_file(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields of ``--config`` (without its scenario, which must be the command line's)."""
    if not args.config:
        return {}
    try:
        from_file = json.loads(Path(args.config).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        parser.error(f"--config {args.config}: {error}")
    if not isinstance(from_file, dict):
        parser.error(f"--config {args.config}: expected a JSON object of TrainConfig fields")
    unknown = unknown_fields(from_file)
    if unknown:
        parser.error(f"--config {args.config}: unknown training options {unknown}")
    if from_file.pop("scenario", args.scenario) != args.scenario:
        parser.error(f"--config {args.config} is for another scenario than {args.scenario!r}")
    return from_file


def _options_from_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields the options name (``--constant`` ones as ``system_constants``)."""
    from_flags = {name: getattr(args, name) for name in CLI_FIELDS if getattr(args, name) is not None}
    if args.constant:
        constants = {}
        for item in args.constant:
            name, equals, text = item.partition("=")
            try:
                constants[name] = json.loads(text)
            except json.JSONDecodeError:
                equals = ""
            if not equals or not name:
                parser.error(f"--constant {item!r}: expected NAME=VALUE with a JSON value, e.g. ground_avoidance=true")
        from_flags["system_constants"] = constants
    return from_flags


def _resumed_config(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    run_dir: Path,
    overrides: dict[str, Any],
    from_flags: dict[str, Any],
) -> tuple[TrainConfig, dict[str, Any]]:
    """The checkpoint's configuration with the session settings of ``overrides``, and the checkpoint;
    the command line is refused where it names another scenario or changes the training."""
    checkpoint = run_dir / CHECKPOINT_FILE
    try:
        payload = read_checkpoint(checkpoint)
    except (FileNotFoundError, ValueError) as error:
        parser.error(f"--resume: {error}")
    saved = payload["config"]
    if saved.get("scenario") != args.scenario:
        parser.error(
            f"--resume: checkpoint {checkpoint} is a run of {saved.get('scenario')!r}, not of {args.scenario!r} "
            "as the command line says (pass that scenario, or another --run-dir)"
        )
    changes = [
        f"{'--' + name.replace('_', '-') if name in from_flags else f'{name} in --config {args.config}'} "
        f"{overrides[name]!r} (the checkpoint has {saved.get(name)!r})"
        for name in changed_training_fields(saved, overrides)
    ]
    if changes:
        parser.error(
            f"--resume continues the run in {run_dir} as its checkpoint configured it, but "
            + ", ".join(changes)
            + " would change that training; leave them out, or start a new run in another --run-dir"
        )
    # a moved terminal model or counterexamples file is taken from where the command line says;
    # the trainer refuses it unless its SHA-256 is the checkpoint's
    values = {**saved, **{name: value for name, value in overrides.items() if name in RESUME_MAY_SET}}
    try:
        return TrainConfig.from_dict(values), payload
    except (TypeError, ValueError) as error:
        parser.error(f"--resume: checkpoint {checkpoint} holds an invalid configuration: {error}")


def _new_config(
    parser: argparse.ArgumentParser, args: argparse.Namespace, run_dir: Path, overrides: dict[str, Any]
) -> TrainConfig:
    """The scenario's default recipe with ``overrides``, for a run folder without a checkpoint."""
    checkpoint = run_dir / CHECKPOINT_FILE
    if checkpoint.exists():
        parser.error(f"{checkpoint} exists: pass --resume to continue it or another --run-dir")
    try:
        return default_config(args.scenario, **overrides)
    except (TypeError, ValueError) as error:
        parser.error(str(error))


def _check_destination(parser: argparse.ArgumentParser, config: TrainConfig, out_dir: Path, overwrite: bool) -> None:
    """Refuse, before any training, an output that is a file or already a model, and CUDA without a GPU."""
    if out_dir.exists() and not out_dir.is_dir():
        parser.error(f"--out {out_dir} is a file, not a folder")
    if (out_dir / METADATA_FILE).exists() and not overwrite:
        parser.error(
            f"{out_dir} already holds a model ({METADATA_FILE}): pass --overwrite to replace it, "
            "or another --out (the default is RUN_DIR/model)"
        )
    if config.device == "cuda" and not torch.cuda.is_available():
        parser.error("device 'cuda' asked for, but torch sees no CUDA device (pass --device cpu)")


def _ready_trainer(
    parser: argparse.ArgumentParser,
    config: TrainConfig,
    run_dir: Path,
    payload: dict[str, Any] | None,
    replicas: Replicas,
) -> Trainer:
    """This rank's trainer, restored from the checkpoint ``payload`` (if resuming) or started from ``init_from``."""
    try:
        trainer = Trainer(config, run_dir, replicas)
    except ValueError as error:
        parser.error(str(error))
    if payload is not None:
        try:
            trainer.load_checkpoint(payload)
        except ValueError as error:
            parser.error(f"--resume: {error}")
        if replicas.is_main:
            print(f"resumed {run_dir} at step {trainer.step}/{config.steps}")
    elif config.init_from:
        try:
            trainer.initialise_from_model(config.init_from)
        except (FileNotFoundError, ValueError) as error:
            parser.error(f"--init-from: {error}")
    return trainer


def cpu_seconds(summary: dict) -> str:
    """The printed " (N CPU-s)" of a summary that knows its CPU time, else an empty string."""
    cpu = summary.get("cpu_time_s")
    return "" if cpu is None else f" ({cpu:.0f} CPU-s)"


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python train_filter.py SCENARIO [options]``; see ``--help``."""
    load_plugins(argv)  # before the parser is built: the scenarios they register are choices
    parser = build_parser()
    args = parser.parse_args(argv)
    run_dir = Path(args.run_dir or Path("runs") / args.scenario)
    out_dir = Path(args.out) if args.out else run_dir / "model"

    from_file = _options_from_file(parser, args)
    from_flags = _options_from_flags(parser, args)
    overrides = {**from_file, **from_flags}
    payload = None
    if args.resume:
        config, payload = _resumed_config(parser, args, run_dir, overrides, from_flags)
    else:
        config = _new_config(parser, args, run_dir, overrides)
    _check_destination(parser, config, out_dir, args.overwrite)
    replicas = join_process_group(config.device)  # a world of one outside torchrun
    finished = False
    try:
        trainer = _ready_trainer(parser, config, run_dir, payload, replicas)
        summary = trainer.train(progress=not args.no_progress)
        out = export_model(trainer, out_dir, summary) if replicas.is_main else None
        finished = True
    finally:
        replicas.close(together=finished)
    if not replicas.is_main:
        return 0
    ranks = f" on {replicas.world_size} ranks" if replicas.distributed else ""
    print(
        f"trained {config.scenario}: {summary['steps']} steps{ranks} in {summary['wall_clock_s']:.0f} s"
        f"{cpu_seconds(summary)}, {summary['samples_per_s']:,} samples/s; model written to {out}"
    )
    return 0
