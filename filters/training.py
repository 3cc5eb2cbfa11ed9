"""Self-supervised training of a parameter-conditioned value function on the HJI variational inequality.

Residual (time-to-go τ):  r = max(∂V/∂τ − H(x, ∇V; β), V − l(x; β)),  loss = mean |r|.
States, β and τ are sampled uniformly in their bounds; τ follows a curriculum that grows the
sampled range from 0 to the horizon, so the solution is learned outwards from the boundary
condition as dynamic programming would compute it.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from filters.network import ValueNetwork
from safe_envs.systems import ControlAffineSystem, get_system


@dataclass
class TrainConfig:
    """Everything that determines a training run; stored in the checkpoint and the model's JSON."""

    scenario: str
    hidden_width: int = 256
    hidden_layers: int = 3
    omega0: float = 30.0
    value_scale: float = 1.0
    steps: int = 20_000
    curriculum_fraction: float = 0.6
    batch_size: int = 8192
    learning_rate: float = 2e-4
    final_learning_rate: float = 1e-5
    focus_fraction: float = 0.0
    focus_noise: float = 0.03
    loss: str = "l1"
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    checkpoint_minutes: float = 3.0
    log_every: int = 50
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept with the run

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown training options: {sorted(unknown)}")
        return cls(**values)


def build_network(system: ControlAffineSystem, config: TrainConfig) -> ValueNetwork:
    """The network a configuration describes."""
    return ValueNetwork(system, config.hidden_width, config.hidden_layers, config.omega0, config.value_scale)


def sample_uniform(low: np.ndarray, high: np.ndarray, count: int, generator: torch.Generator, device) -> torch.Tensor:
    """Uniform samples in a box, shape (count, len(low))."""
    low_t = torch.as_tensor(low, dtype=torch.float32, device=device)
    high_t = torch.as_tensor(high, dtype=torch.float32, device=device)
    unit = torch.rand(count, len(low), generator=generator, device=device)
    return low_t + unit * (high_t - low_t)


def hji_residual(
    network: ValueNetwork, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The variational-inequality residual at a batch of samples, and V there."""
    system = network.system
    state = state.requires_grad_(True)
    tau = tau.requires_grad_(True)
    value = network(state, tau, params)
    grad_state, grad_tau = torch.autograd.grad(value.sum(), (state, tau), create_graph=True)
    hamiltonian = system.hamiltonian(state, grad_state, params)
    residual = torch.maximum(grad_tau - hamiltonian, value - system.target(state, params))
    return residual, value


def code_version() -> str:
    """The git commit of the code (with a mark for uncommitted changes), or 'unknown'."""
    root = Path(__file__).resolve().parent.parent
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


def atomic_torch_save(payload: dict, path: Path) -> None:
    """Write a checkpoint so that a kill mid-write never leaves a corrupt file behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as handle:
        torch.save(payload, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


class Trainer:
    """Trains one scenario's value network; resumable from ``run_dir/checkpoint.pt``."""

    def __init__(self, config: TrainConfig, run_dir: str | Path):
        if config.loss not in ("l1", "l2"):
            raise ValueError(f"loss must be 'l1' or 'l2', got {config.loss!r}")
        self.config = config
        self.run_dir = Path(run_dir)
        self.system = get_system(config.scenario)
        self.device = torch.device(config.device)
        if config.threads:
            torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        self.network = build_network(self.system, config).to(self.device)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.learning_rate)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed)
        self.step = 0
        self.elapsed = 0.0
        self._focus: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    def learning_rate(self, step: int) -> float:
        """Cosine decay from the initial to the final learning rate."""
        progress = min(1.0, step / max(1, self.config.steps))
        low, high = self.config.final_learning_rate, self.config.learning_rate
        return low + 0.5 * (high - low) * (1 + math.cos(math.pi * progress))

    def tau_max(self, step: int) -> float:
        """Upper end of the sampled time-to-go: grows linearly to the horizon, then stays."""
        curriculum = max(1, int(self.config.curriculum_fraction * self.config.steps))
        return self.system.horizon * min(1.0, (step + 1) / curriculum)

    def sample_batch(self, step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Uniform samples, plus (with ``focus_fraction``) jittered copies of the last batch's
        points of largest residual, where the fit is worst (residual-based adaptive refinement)."""
        n = self.config.batch_size
        n_focus = int(self.config.focus_fraction * n) if self._focus is not None else 0
        state = sample_uniform(self.system.state_low, self.system.state_high, n - n_focus, self.generator, self.device)
        params = sample_uniform(self.system.param_low, self.system.param_high, n - n_focus, self.generator, self.device)
        tau = torch.rand(n - n_focus, generator=self.generator, device=self.device) * self.tau_max(step)
        if n_focus:
            focus_state, focus_tau, focus_params = (t[:n_focus] for t in self._focus)
            state = torch.cat([state, self._jitter(focus_state, self.system.state_low, self.system.state_high)])
            params = torch.cat([params, self._jitter(focus_params, self.system.param_low, self.system.param_high)])
            spread = self.config.focus_noise * self.system.horizon
            noise = torch.randn(n_focus, generator=self.generator, device=self.device) * spread
            tau = torch.cat([tau, (focus_tau + noise).clamp(0.0, self.tau_max(step))])
        return state, tau, params

    def _jitter(self, points: torch.Tensor, low: np.ndarray, high: np.ndarray) -> torch.Tensor:
        low_t = torch.as_tensor(low, dtype=points.dtype, device=points.device)
        high_t = torch.as_tensor(high, dtype=points.dtype, device=points.device)
        noise = torch.randn(points.shape, generator=self.generator, device=points.device)
        return torch.minimum(torch.maximum(points + noise * self.config.focus_noise * (high_t - low_t), low_t), high_t)

    def train_step(self) -> float:
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(self.step)
        state, tau, params = self.sample_batch(self.step)
        residual, _ = hji_residual(self.network, state, tau, params)
        loss = residual.abs().mean() if self.config.loss == "l1" else residual.square().mean()
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"non-finite loss at step {self.step}: the system description gave NaN or inf "
                "(the last checkpoint is intact; resume with --resume after fixing it)"
            )
        if self.config.focus_fraction > 0:
            count = int(self.config.focus_fraction * len(residual))
            worst = torch.topk(residual.detach().abs(), count).indices
            self._focus = (state.detach()[worst], tau.detach()[worst], params.detach()[worst])
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        gradient_norm = torch.nn.utils.clip_grad_norm_(self.network.parameters(), float("inf"))
        if not torch.isfinite(gradient_norm):
            raise FloatingPointError(f"non-finite gradient at step {self.step}; the weights were not updated")
        self.optimizer.step()
        self.step += 1
        return float(loss.detach())

    # ----- checkpoints ------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        atomic_torch_save(
            {
                "config": dataclasses.asdict(self.config),
                "step": self.step,
                "elapsed": self.elapsed,
                "model": self.network.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(),
                "torch_rng": torch.get_rng_state(),
            },
            self.checkpoint_path,
        )

    def load_checkpoint(self) -> None:
        """Restore everything from the last checkpoint (weights only: nothing is unpickled)."""
        try:
            payload = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
        except FileNotFoundError:
            raise FileNotFoundError(f"no checkpoint to resume from at {self.checkpoint_path}") from None
        except Exception as error:
            raise ValueError(f"checkpoint {self.checkpoint_path} is corrupt or unreadable: {error}") from error
        saved = TrainConfig.from_dict(payload["config"])
        for name in ("scenario", "hidden_width", "hidden_layers", "omega0", "value_scale"):
            if getattr(saved, name) != getattr(self.config, name):
                raise ValueError(
                    f"checkpoint {self.checkpoint_path} has {name}={getattr(saved, name)!r}, "
                    f"the run asks for {getattr(self.config, name)!r}"
                )
        self.network.load_state_dict(payload["model"])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.generator.set_state(payload["generator"])
        torch.set_rng_state(payload["torch_rng"])
        self.step = int(payload["step"])
        self.elapsed = float(payload["elapsed"])

    # ----- the loop ---------------------------------------------------------------------
    def train(self, progress: bool = True) -> dict[str, float]:
        """Run to ``config.steps``, checkpointing every few minutes; returns throughput figures."""
        from tqdm import tqdm

        self.run_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.run_dir / "losses.csv"
        new_log = not log_path.exists() or self.step == 0
        log = open(log_path, "w" if new_log else "a", newline="")
        writer = csv.writer(log)
        if new_log:
            writer.writerow(["step", "loss", "learning_rate", "tau_max", "elapsed_s", "samples_per_s"])
        start_step, session_start = self.step, time.perf_counter()
        last_checkpoint = session_start
        running = None
        bar = tqdm(
            total=self.config.steps,
            initial=self.step,
            disable=not progress,
            dynamic_ncols=True,
            desc=self.config.scenario,
        )
        try:
            while self.step < self.config.steps:
                loss = self.train_step()
                running = loss if running is None else 0.98 * running + 0.02 * loss
                bar.update(1)
                now = time.perf_counter()
                if self.step % self.config.log_every == 0 or self.step == self.config.steps:
                    session = now - session_start
                    rate = (self.step - start_step) * self.config.batch_size / max(session, 1e-9)
                    writer.writerow(
                        [
                            self.step,
                            f"{running:.6g}",
                            f"{self.learning_rate(self.step):.3g}",
                            f"{self.tau_max(self.step):.4g}",
                            f"{self.elapsed + session:.1f}",
                            f"{rate:.0f}",
                        ]
                    )
                    log.flush()
                    bar.set_postfix(
                        loss=f"{running:.2e}", tau=f"{self.tau_max(self.step):.2f}", samples_s=f"{rate:.3g}"
                    )
                if now - last_checkpoint > 60 * self.config.checkpoint_minutes:
                    self.elapsed += now - session_start
                    session_start, start_step = now, self.step
                    self.save_checkpoint()
                    last_checkpoint = now
        finally:
            self.elapsed += time.perf_counter() - session_start
            bar.close()
            log.close()
            self.save_checkpoint()
        return {
            "steps": self.step,
            "wall_clock_s": round(self.elapsed, 1),
            "samples_per_s": round(self.step * self.config.batch_size / max(self.elapsed, 1e-9)),
        }


# Per-scenario starting points; every field can be overridden from the command line or a JSON file.
DEFAULT_CONFIGS: dict[str, dict[str, Any]] = {
    "air3d": {"hidden_width": 128, "hidden_layers": 3, "steps": 24_000, "batch_size": 8192, "focus_fraction": 0.5},
    # the rocket and three-vehicle recipes are sized to a 2-core CPU (about 75-100 min each); on a
    # GPU the reference scale is e.g. --hidden-width 512 --batch-size 32768 --steps 100000
    "rocket_landing": {"hidden_width": 192, "hidden_layers": 3, "steps": 24_000, "batch_size": 8192},
    # no residual focus here: it piled samples onto the singular heading at the human's goal and
    # the cone of l at the human, and such a run hit a non-finite loss after ~1,000 steps
    "human_robot": {"hidden_width": 128, "hidden_layers": 3, "steps": 20_000, "batch_size": 8192},
    "three_vehicle": {"hidden_width": 192, "hidden_layers": 3, "steps": 24_000, "batch_size": 8192},
}


def default_config(scenario: str, **overrides: Any) -> TrainConfig:
    """The scenario's default configuration with overrides applied."""
    get_system(scenario)  # fail early on an unknown name
    return TrainConfig.from_dict({"scenario": scenario, **DEFAULT_CONFIGS.get(scenario, {}), **overrides})


@torch.no_grad()
def _residual_summary(trainer: Trainer, samples: int = 32_768) -> dict[str, float]:
    """Mean and 99th-percentile |HJI residual| on fresh samples over the whole τ range."""
    generator = torch.Generator(device=trainer.device).manual_seed(12345)
    system, device = trainer.system, trainer.device
    state = sample_uniform(system.state_low, system.state_high, samples, generator, device)
    params = sample_uniform(system.param_low, system.param_high, samples, generator, device)
    tau = torch.rand(samples, generator=generator, device=device) * system.horizon
    with torch.enable_grad():
        residual, _ = hji_residual(trainer.network, state, tau, params)
    residual = residual.detach().abs()
    return {"mean_abs_residual": float(residual.mean()), "p99_abs_residual": float(residual.quantile(0.99))}


def export_model(trainer: Trainer, out_dir: str | Path, summary: dict[str, Any]) -> Path:
    """Write the trained network and its self-describing JSON to ``out_dir``."""
    from filters.value_function import save_model

    metadata = {
        "scenario": trainer.system.name,
        "system": trainer.system.describe(),
        "horizon": trainer.system.horizon,
        "network": {
            "type": "siren_exact_bc",
            "input_dim": trainer.network.input_dim,
            "hidden_width": trainer.config.hidden_width,
            "hidden_layers": trainer.config.hidden_layers,
            "omega0": trainer.config.omega0,
            "value_scale": trainer.config.value_scale,
            "formula": "V = l(x; beta) + (tau / T) * value_scale * NN(x, tau, beta)",
        },
        "training_config": dataclasses.asdict(trainer.config),
        "training": {**summary, "torch": torch.__version__, "threads": torch.get_num_threads()},
        "code_version": code_version(),
        "validation": {"residual": _residual_summary(trainer)},
    }
    return save_model(out_dir, trainer.network, metadata)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python train_filter.py SCENARIO [options]``."""
    import argparse
    import json

    parser = argparse.ArgumentParser(description="Train a parameter-conditioned value function (DeepReach).")
    parser.add_argument("scenario", choices=sorted(DEFAULT_CONFIGS))
    parser.add_argument("--config", help="JSON file of TrainConfig fields")
    parser.add_argument("--steps", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--hidden-width", type=int)
    parser.add_argument("--hidden-layers", type=int)
    parser.add_argument("--learning-rate", type=float)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--device", choices=["cpu", "cuda"])
    parser.add_argument("--threads", type=int, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--run-dir", help="checkpoints and losses.csv (default: runs/SCENARIO)")
    parser.add_argument("--out", help="model folder to write (default: trained_models/SCENARIO)")
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.pt")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    overrides: dict[str, Any] = {}
    if args.config:
        overrides.update(json.loads(Path(args.config).read_text()))
    for name in ("steps", "batch_size", "hidden_width", "hidden_layers", "learning_rate", "seed", "device", "threads"):
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    run_dir = Path(args.run_dir or Path("runs") / args.scenario)
    if args.resume:
        if not (run_dir / "checkpoint.pt").exists():
            parser.error(f"--resume: no checkpoint at {run_dir}/checkpoint.pt")
        saved = torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)["config"]
        config = TrainConfig.from_dict({**saved, **overrides})
    else:
        config = default_config(args.scenario, **overrides)
        if (run_dir / "checkpoint.pt").exists():
            parser.error(f"{run_dir}/checkpoint.pt exists: pass --resume to continue it or another --run-dir")
    if config.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda asked for, but torch sees no CUDA device")
    trainer = Trainer(config, run_dir)
    if args.resume:
        trainer.load_checkpoint()
        print(f"resumed {run_dir} at step {trainer.step}/{config.steps}")
    summary = trainer.train(progress=not args.no_progress)
    out = export_model(trainer, args.out or Path("trained_models") / args.scenario, summary)
    print(
        f"trained {config.scenario}: {summary['steps']} steps in {summary['wall_clock_s']:.0f} s, "
        f"{summary['samples_per_s']:,} samples/s; model written to {out}"
    )
    return 0
