"""The training loop: :class:`Trainer` fits one scenario's value network to the HJI residual.

A run keeps its checkpoint and ``losses.csv`` in its run folder and is resumable from there: the
checkpoint holds everything the next step depends on, so a killed-and-resumed run ends with the
same weights as an uninterrupted one, bit for bit, on the same device and thread count.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import IO, Any

import torch

from filters.training.checkpoint import (
    CHECKPOINT_FILE,
    LOG_FILE,
    atomic_torch_save,
    changed_description_keys,
    changed_training_fields,
    description_record,
    open_loss_log,
    read_checkpoint,
)
from filters.training.fine_tuning import starting_network
from filters.training.loss import hji_residual, residual_loss
from filters.training.sampling import BatchSampler, Box, FocusPoints, SamplingBounds
from filters.training.settings import TrainConfig, build_network, system_for


class Trainer:
    """Trains one scenario's value network; resumable from ``run_dir/checkpoint.pt``."""

    def __init__(self, config: TrainConfig, run_dir: str | Path):
        config.validate()  # again: the fields may have been changed since it was made
        self.config = config
        self.run_dir = Path(run_dir)
        self.system = system_for(config)
        bounds = SamplingBounds.of(self.system, config)  # a margin or box of the wrong shape fails here, not mid-run
        self.device = torch.device(config.device)
        if config.threads:
            torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        self.network = build_network(self.system, config).to(self.device)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.learning_rate)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed)
        self.sampler = BatchSampler(self.system, config, bounds, self.generator, self.device)
        self.step = 0
        self.elapsed = 0.0
        self._focus: FocusPoints | None = None
        self.parent: dict[str, Any] | None = None  # what init_from's model records of its training

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_FILE

    # ----- schedules and samples ---------------------------------------------------------
    def learning_rate(self, step: int) -> float:
        """Cosine decay from the initial to the final learning rate, after ``warmup_steps`` of linear growth."""
        progress = min(1.0, step / max(1, self.config.steps))
        low, high = self.config.final_learning_rate, self.config.learning_rate
        rate = low + 0.5 * (high - low) * (1 + math.cos(math.pi * progress))
        warmup = self.config.warmup_steps
        return rate * min(1.0, (step + 1) / warmup) if warmup else rate

    def tau_max(self, step: int) -> float:
        """Upper end of the sampled time-to-go: grows linearly to (1 + horizon_margin)·T, then stays."""
        return self.sampler.tau_max(step)

    @property
    def param_sampling_bounds(self) -> Box:
        """The β range training samples from: the system's, widened by ``param_margin``."""
        return self.sampler.bounds.params

    def sample_batch(self, step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The (state, τ, β) batch of ``step``, around the last batch's worst points where ``focus_fraction`` asks."""
        return self.sampler.sample_batch(step, self._focus)

    # ----- one step ----------------------------------------------------------------------
    def train_step(self) -> float:
        """One optimiser step on a fresh batch; returns the batch's loss. Raises FloatingPointError,
        leaving the weights as they were, on a non-finite loss or gradient."""
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(self.step)
        state, tau, params = self.sample_batch(self.step)
        residual, _ = hji_residual(self.network, state, tau, params)
        loss = residual_loss(residual, self.config.loss)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"non-finite loss at step {self.step}: the system description gave NaN or inf "
                "(the last checkpoint is intact; resume with --resume after fixing it)"
            )
        if self.config.focus_fraction > 0:
            self._focus = self._worst_points(residual, state, tau, params)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        gradient_norm = torch.nn.utils.clip_grad_norm_(self.network.parameters(), float("inf"))
        if not torch.isfinite(gradient_norm):
            raise FloatingPointError(f"non-finite gradient at step {self.step}; the weights were not updated")
        self.optimizer.step()
        self.step += 1
        return float(loss.detach())

    def _worst_points(
        self, residual: torch.Tensor, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor
    ) -> FocusPoints:
        """The ``focus_fraction`` of the batch with the largest |residual|, which the next batch resamples."""
        count = int(self.config.focus_fraction * len(residual))
        worst = torch.topk(residual.detach().abs(), count).indices
        return state.detach()[worst], tau.detach()[worst], params.detach()[worst]

    # ----- starting from a model ---------------------------------------------------------
    def initialise_from_model(self, directory: str | Path) -> dict[str, Any]:
        """Start from a saved model's weights (safetensors, hash-checked); returns what it records of
        its own training, kept as ``self.parent`` for the exported JSON.

        Refuses a model of another scenario, system description (constants included) or network
        shape, naming what differs; a model narrower than the run is grown into its width
        (:meth:`ValueNetwork.widened`, the same V to start), which the parent records.
        """
        loaded, parent = starting_network(directory, self.system, self.network, self.device)
        self.network.load_folded(loaded)
        self.parent = parent
        return self.parent

    # ----- checkpoints -------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Write everything the next step depends on to :attr:`checkpoint_path`, atomically."""
        atomic_torch_save(
            {
                "config": dataclasses.asdict(self.config),
                "system": description_record(self.system),
                "step": self.step,
                "elapsed": self.elapsed,
                "model": self.network.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(),
                "torch_rng": torch.get_rng_state(),
                # the last batch's worst points, which the next batch resamples (None before step 1)
                "focus": None if self._focus is None else tuple(t.cpu() for t in self._focus),
                "parent": json.dumps(self.parent),
            },
            self.checkpoint_path,
        )

    def load_checkpoint(self, payload: dict[str, Any] | None = None) -> None:
        """Restore everything from the last checkpoint (or from ``payload``, what
        :func:`read_checkpoint` returned for it); weights only: nothing is unpickled.

        The checkpoint's configuration must equal this trainer's in every field but
        :data:`~filters.training.settings.SESSION_FIELDS`, so that the resumed run is the run the checkpoint began.
        """
        if payload is None:
            payload = read_checkpoint(self.checkpoint_path)
        self._check_same_run(payload)
        self._restore_state(payload)

    def _check_same_run(self, payload: dict[str, Any]) -> None:
        """Refuse, naming what differs, a checkpoint of another configuration or system description."""
        path = self.checkpoint_path
        try:
            saved_config = TrainConfig.from_dict(payload["config"])
        except (TypeError, ValueError) as error:
            raise ValueError(f"checkpoint {path} holds an invalid configuration: {error}") from error
        saved, asked = dataclasses.asdict(saved_config), dataclasses.asdict(self.config)
        differences = [
            f"{name}={saved[name]!r} (the run asks for {asked[name]!r})"
            for name in changed_training_fields(saved, asked)
        ]
        if differences:
            raise ValueError(f"checkpoint {path} is of another run: it has " + ", ".join(differences))
        recorded = payload.get("system")
        current = description_record(self.system)
        if recorded is not None and recorded != current:
            raise ValueError(
                f"checkpoint {path} was trained on another description of {self.system.name}: "
                f"{', '.join(changed_description_keys(recorded, current))} differ from this code's"
            )

    def _restore_state(self, payload: dict[str, Any]) -> None:
        """Load the weights, optimiser, random generators, focus points and counters of ``payload``."""
        try:
            self.network.load_state_dict(payload["model"])
            self.optimizer.load_state_dict(payload["optimizer"])
            self.generator.set_state(payload["generator"])
            torch.set_rng_state(payload["torch_rng"])
        except (RuntimeError, TypeError, ValueError, KeyError) as error:
            raise ValueError(
                f"checkpoint {self.checkpoint_path} does not fit this trainer (written on another device "
                f"than {self.config.device!r}?): {error}"
            ) from error
        focus = payload.get("focus")
        self._focus = None if focus is None else tuple(t.to(self.device) for t in focus)
        self.step = int(payload["step"])
        self.elapsed = float(payload["elapsed"])
        parent = payload.get("parent")
        self.parent = json.loads(parent) if isinstance(parent, str) else None

    # ----- the loop ----------------------------------------------------------------------
    def train(self, progress: bool = True) -> dict[str, float]:
        """Run to ``config.steps``, checkpointing every ``checkpoint_minutes`` (and every
        ``checkpoint_every_steps``, if set) and at the end; returns throughput figures."""
        from tqdm import tqdm

        if self.step == 0 and self.config.init_from and self.parent is None:
            self.initialise_from_model(self.config.init_from)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log, writer = open_loss_log(self.run_dir / LOG_FILE, self.step)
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
                    rate = (self.step - start_step) * self.config.batch_size / max(now - session_start, 1e-9)
                    self._log_progress(log, writer, bar, running, self.elapsed + (now - session_start), rate)
                if self.step < self.config.steps and self._checkpoint_due(now - last_checkpoint):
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

    def _checkpoint_due(self, since_last: float) -> bool:
        """Whether a checkpoint is due now: every ``checkpoint_every_steps`` steps (if set), or when
        ``checkpoint_minutes`` have passed since the last one."""
        every = self.config.checkpoint_every_steps
        due = bool(every) and self.step % every == 0
        return due or since_last > 60 * self.config.checkpoint_minutes

    def _log_progress(self, log: IO[str], writer: Any, bar: Any, running: float, elapsed: float, rate: float) -> None:
        """One row of ``losses.csv`` (flushed, so that a killed run keeps it) and the progress bar's figures."""
        writer.writerow(
            [
                self.step,
                f"{running:.6g}",
                f"{self.learning_rate(self.step):.3g}",
                f"{self.tau_max(self.step):.4g}",
                f"{elapsed:.1f}",
                f"{rate:.0f}",
            ]
        )
        log.flush()
        bar.set_postfix(loss=f"{running:.2e}", tau=f"{self.tau_max(self.step):.2f}", samples_s=f"{rate:.3g}")
