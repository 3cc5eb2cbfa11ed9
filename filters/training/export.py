"""Writing a trained network as a self-describing model folder (``model.safetensors`` + ``model.json``)."""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path
from typing import Any

import torch

from filters.model.file_format import network_description, save_model
from filters.training.loss import hji_residual
from filters.training.sampling import sample_uniform
from filters.training.trainer import Trainer

VALIDATION_SEED = 12345  # the residual check draws the same samples for every model


def code_version() -> str:
    """The git commit of the code (with a mark for uncommitted changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


@torch.no_grad()
def residual_summary(trainer: Trainer, samples: int = 32_768) -> dict[str, float]:
    """Mean and 99th-percentile |HJI residual| on fresh samples over the τ range the network learns."""
    generator = torch.Generator(device=trainer.device).manual_seed(VALIDATION_SEED)
    system, device = trainer.system, trainer.device
    state = sample_uniform(system.state_low, system.state_high, samples, generator, device)
    params = sample_uniform(system.beta_low, system.beta_high, samples, generator, device)
    # after a terminal model of horizon T1, over [T1, T]: below it the network is the terminal model
    seam = trainer.network.terminal_horizon
    tau = torch.rand(samples, generator=generator, device=device) * (system.horizon - seam)
    if seam:
        tau += seam
    with torch.enable_grad():
        residual, _ = hji_residual(trainer.network, state, tau, params)
    residual = residual.detach().abs()
    return {"mean_abs_residual": float(residual.mean()), "p99_abs_residual": float(residual.quantile(0.99))}


def export_model(trainer: Trainer, out_dir: str | Path, summary: dict[str, Any]) -> Path:
    """Write the trained network (any relative-input map folded in) and its self-describing JSON."""
    network = trainer.network.folded()
    metadata = {
        "scenario": trainer.system.name,
        "system": trainer.system.describe(),
        "horizon": trainer.system.horizon,
        "network": network_description(network),
        "training_config": dataclasses.asdict(trainer.config),
        "training": {**summary, "torch": torch.__version__, "threads": torch.get_num_threads()},
        **({"initialised_from": trainer.parent} if trainer.parent else {}),
        "code_version": code_version(),
        "validation": {"residual": residual_summary(trainer)},
    }
    return save_model(out_dir, network, metadata)
