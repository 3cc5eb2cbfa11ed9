"""The training loop: :class:`Trainer` fits one scenario's value network to the HJI residual.

A run keeps its checkpoint and ``losses.csv`` in its run folder and is resumable from there: the
checkpoint holds everything the next step depends on, so a killed-and-resumed run ends with the
same weights as an uninterrupted one, bit for bit, on the same device and thread count.

Under torchrun the trainer is one rank of a data-parallel run (:class:`Replicas`, from
:mod:`filters.training.distributed`): each rank samples its share of the global batch, the loss
and the gradients are averaged across ranks, the residual-focus points are chosen from the whole
batch, and rank 0 alone writes the checkpoint (with every rank's sampler state) and the log.
Schedules count global steps, so they are those of one process with the same batch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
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
from filters.training.counterexample_points import Counterexamples, file_sha256
from filters.training.distributed import Replicas, rank_seed
from filters.training.fine_tuning import starting_network
from filters.training.loss import hji_residual, residual_loss
from filters.training.sampling import BatchSampler, Box, FocusPoints, SamplingBounds
from filters.training.settings import TrainConfig, build_network, system_for


def default_threads(world_size: int = 1) -> int:
    """torch's CPU threads where ``threads`` is 0: the cores this process may run on but one, shared
    by the ``world_size`` ranks of a data-parallel run, and at least one.

    torch splits every operation over its threads and waits for the slowest, so a thread on a core
    that another process also wants holds every step back: on the 2-core host, two threads made a
    quarter of their idle rate while one core was busy, one thread kept 95 % of its own
    (``benchmarks/training_scaling.py``). Leaving one core to the rest of the machine keeps the
    rate when it is not idle; ``--threads`` sets any count."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, (cores - 1) // max(1, world_size))


class Trainer:
    """Trains one scenario's value network; resumable from ``run_dir/checkpoint.pt``.

    ``replicas`` places it among the ranks of a data-parallel run (the default: a plain run of one).
    """

    def __init__(self, config: TrainConfig, run_dir: str | Path, replicas: Replicas | None = None):
        config.validate()  # again: the fields may have been changed since it was made
        self.config = config
        self.run_dir = Path(run_dir)
        self.replicas = replicas or Replicas()
        world_size = self.replicas.world_size
        if config.batch_size < world_size:
            raise ValueError(f"batch_size {config.batch_size} is the global batch, less than the {world_size} ranks")
        self.system = system_for(config)
        bounds = SamplingBounds.of(self.system, config)  # a margin or box of the wrong shape fails here, not mid-run
        self.device = self.replicas.device(config.device)
        if config.threads or self.device.type == "cpu":
            torch.set_num_threads(config.threads or default_threads(world_size))
        torch.manual_seed(config.seed)  # the same initial weights on every rank
        self.network = build_network(self.system, config).to(self.device)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.learning_rate)
        seed = rank_seed(config.seed, self.replicas.rank, world_size)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.sampler = BatchSampler(
            self.system,
            config,
            bounds,
            self.generator,
            self.device,
            self.replicas.rank,
            world_size,
            tau_offset=self.network.terminal_horizon,
        )
        self.step = 0
        self.elapsed = 0.0
        #: this process's CPU seconds in the training loop (all its threads), summed over sessions:
        #: what the run costs on a shared machine, where wall-clock times threads differs from it
        self.cpu_time = 0.0
        self._focus: FocusPoints | None = None
        self._counterexamples, self.counterexamples_sha256 = self._load_counterexamples()
        self.parent: dict[str, Any] | None = None  # what init_from's model records of its training

    def _load_counterexamples(self) -> tuple[tuple[torch.Tensor, ...] | None, str | None]:
        """The ``counterexamples`` file's points as tensors (state, τ, β, outcome), and its SHA-256."""
        if not self.config.counterexamples:
            return None, None
        found = Counterexamples.load(self.config.counterexamples, self.system)
        if not len(found):
            raise ValueError(f"counterexamples file {self.config.counterexamples} holds no points")
        tensors = tuple(
            torch.as_tensor(array, dtype=torch.float32, device=self.device)
            for array in (found.state, found.tau, found.params, found.bound)
        )
        return tensors, file_sha256(self.config.counterexamples)

    def counterexample_loss(self) -> torch.Tensor:
        """mean relu(sign · (V − outcome)) over ``counterexample_batch`` points drawn (with the run's
        generator, so a resumed run draws the same) from the counterexamples: how far V promises more
        than the model's own play keeps there."""
        state, tau, params, bound = self._counterexamples
        count = self.config.counterexample_batch
        pick = torch.randint(len(tau), (count,), generator=self.generator, device=self.device)
        sign = -1.0 if self.system.problem == "reach" else 1.0
        return torch.relu(sign * (self.network(state[pick], tau[pick], params[pick]) - bound[pick])).mean()

    @property
    def terminal_sha256(self) -> str | None:
        """The SHA-256 of the terminal model's weights (time-marching), None without one."""
        terminal = self.network.terminal
        return None if terminal is None else terminal.source[1]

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
        """This rank's share of the (state, τ, β) batch of ``step`` (the whole batch in a plain
        run), around the last batch's worst points where ``focus_fraction`` asks."""
        return self.sampler.sample_batch(step, self._focus)

    # ----- one step ----------------------------------------------------------------------
    def train_step(self) -> float:
        """One optimiser step on a fresh batch; returns the batch's loss (over all ranks). Raises
        FloatingPointError, leaving the weights as they were, on a non-finite loss or gradient
        (on every rank together: both are the ranks' averages)."""
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate(self.step)
        state, tau, params = self.sample_batch(self.step)
        residual, _ = hji_residual(self.network, state, tau, params)
        local_loss = residual_loss(residual, self.config.loss)
        if self._counterexamples is not None:
            local_loss = local_loss + self.config.counterexample_weight * self.counterexample_loss()
        share = len(residual) / self.config.batch_size  # this rank's fraction of the global batch
        loss = self.replicas.weighted_sum(local_loss, share)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"non-finite loss at step {self.step}: the system description gave NaN or inf "
                "(the last checkpoint is intact; resume with --resume after fixing it)"
            )
        if self.config.focus_fraction > 0:
            self._focus = self._worst_points(residual, state, tau, params)
        self.optimizer.zero_grad(set_to_none=True)
        local_loss.backward()
        self.replicas.average_gradients(self.network.parameters(), share)
        gradient_norm = torch.nn.utils.clip_grad_norm_(self.network.parameters(), float("inf"))
        if not torch.isfinite(gradient_norm):
            raise FloatingPointError(f"non-finite gradient at step {self.step}; the weights were not updated")
        self.optimizer.step()
        self.step += 1
        return float(loss.detach())

    def _worst_points(
        self, residual: torch.Tensor, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor
    ) -> FocusPoints:
        """The ``focus_fraction`` of the global batch with the largest |residual|, which the next
        batch resamples: each rank's worst candidates gathered, the same choice on every rank."""
        count = int(self.config.focus_fraction * self.config.batch_size)
        score = residual.detach().abs()
        if not self.replicas.distributed:
            worst = torch.topk(score, count).indices
            return state.detach()[worst], tau.detach()[worst], params.detach()[worst]
        mine = torch.topk(score, min(count, len(score))).indices
        rows = torch.cat([score[mine, None], state.detach()[mine], tau.detach()[mine, None], params.detach()[mine]], 1)
        rows = self.replicas.all_gather_rows(rows, count, fill=-1.0)  # a |residual| of -1 is never chosen
        worst = rows[torch.topk(rows[:, 0], count).indices]
        dim = self.system.state_dim
        return worst[:, 1 : 1 + dim].contiguous(), worst[:, 1 + dim].contiguous(), worst[:, 2 + dim :].contiguous()

    # ----- starting from a model ---------------------------------------------------------
    def initialise_from_model(self, directory: str | Path) -> dict[str, Any]:
        """Start from a saved model's weights (safetensors, hash-checked); returns what it records of
        its own training, kept as ``self.parent`` for the exported JSON.

        Refuses a model of another scenario, system description (constants included) or network
        shape, naming what differs; a model narrower than the run is grown into its width
        (:meth:`ValueNetwork.widened`, the same V to start), which the parent records. A
        time-marched model may continue on another terminal of the same horizon (the parent
        records the one replaced).
        """
        loaded, parent = starting_network(directory, self.system, self.network, self.device)
        self.network.load_folded(loaded)
        self.parent = parent
        return self.parent

    # ----- checkpoints -------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        """Write everything the next step depends on to :attr:`checkpoint_path`, atomically; every
        rank calls it (their sampler states are gathered), rank 0 alone writes."""
        generators = self.replicas.all_gather_states(self.generator.get_state())
        if not self.replicas.is_main:
            return
        atomic_torch_save(
            {
                "config": dataclasses.asdict(self.config),
                "system": description_record(self.system),
                "step": self.step,
                "elapsed": self.elapsed,
                "cpu_time": self.cpu_time,
                "model": self.network.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(),
                # each rank's sampler state, in rank order (one in a plain run), and their number
                "world_size": self.replicas.world_size,
                "rank_generators": generators,
                "torch_rng": torch.get_rng_state(),
                # the last batch's worst points, which the next batch resamples (None before step 1)
                "focus": None if self._focus is None else tuple(t.cpu() for t in self._focus),
                "parent": json.dumps(self.parent),
                # the terminal model's weights the run continues (None without one), checked on resume
                "terminal_sha256": self.terminal_sha256,
                "counterexamples_sha256": self.counterexamples_sha256,
            },
            self.checkpoint_path,
        )

    def load_checkpoint(self, payload: dict[str, Any] | None = None) -> None:
        """Restore everything from the last checkpoint (or from ``payload``, what
        :func:`read_checkpoint` returned for it); weights only: nothing is unpickled.

        The checkpoint's configuration must equal this trainer's in every field but
        :data:`~filters.training.settings.SESSION_FIELDS`, and its world size this one's, so that the
        resumed run is the run the checkpoint began. Every rank loads it and takes its own sampler state.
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
        saved_world = payload.get("world_size", 1)
        world = self.replicas.world_size
        if saved_world != world:
            launch = "a plain run" if saved_world == 1 else f"torchrun --nproc_per_node={saved_world} (in all)"
            raise ValueError(
                f"checkpoint {path} was written by a run of {saved_world} rank(s), and this session has {world}: "
                f"each rank draws its share of the batch from its own random stream, so resume it with {launch}"
            )
        saved_terminal = payload.get("terminal_sha256")
        if saved_terminal != self.terminal_sha256:
            raise ValueError(
                f"checkpoint {path} continues a terminal model of weights {saved_terminal}, and "
                f"{self.config.terminal_model or 'no terminal model'} has {self.terminal_sha256}: the terminal "
                "model was retrained or replaced since the run began; restore it (or, if it moved, name its "
                "place with --terminal-model), or start a new run"
            )
        saved_counterexamples = payload.get("counterexamples_sha256")
        if saved_counterexamples != self.counterexamples_sha256:
            raise ValueError(
                f"checkpoint {path} trained on counterexamples of SHA-256 {saved_counterexamples}, and "
                f"{self.config.counterexamples or 'no file'} has {self.counterexamples_sha256}: the file changed "
                "since the run began; restore it, or start a new run"
            )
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
            generators = payload.get("rank_generators") or [payload["generator"]]
            self.generator.set_state(generators[self.replicas.rank])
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
        # None: a checkpoint written before CPU time was kept, whose earlier sessions are not known
        cpu_time = payload.get("cpu_time")
        self.cpu_time = float("nan") if cpu_time is None else float(cpu_time)
        parent = payload.get("parent")
        self.parent = json.loads(parent) if isinstance(parent, str) else None

    # ----- the loop ----------------------------------------------------------------------
    def train(self, progress: bool = True) -> dict[str, float]:
        """Run to ``config.steps``, checkpointing every ``checkpoint_minutes`` (and every
        ``checkpoint_every_steps``, if set) and at the end; returns throughput figures (over all ranks).

        Every rank calls it; rank 0 alone shows progress and writes the log and the checkpoints. In a
        data-parallel run the final checkpoint is written only where the ranks stop together (the
        end, a non-finite loss): after another error on one rank, the others may be mid-step, and
        the last periodic checkpoint is the one to resume from.
        """
        from tqdm import tqdm

        if self.step == 0 and self.config.init_from and self.parent is None:
            self.initialise_from_model(self.config.init_from)
        self.replicas.broadcast_parameters(self.network)  # every rank starts from rank 0's weights
        main = self.replicas.is_main
        log, writer = None, None
        if main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            log, writer = open_loss_log(self.run_dir / LOG_FILE, self.step)
        start_step, session_start = self.step, time.perf_counter()
        session_cpu = time.process_time()
        last_checkpoint = session_start
        running = None
        bar = tqdm(
            total=self.config.steps,
            initial=self.step,
            disable=not (progress and main),
            dynamic_ncols=True,
            desc=self.config.scenario,
        )
        together = True  # whether all ranks leave the loop at the same point (always so in a plain run)
        try:
            while self.step < self.config.steps:
                loss = self.train_step()
                running = loss if running is None else 0.98 * running + 0.02 * loss
                bar.update(1)
                now = time.perf_counter()
                if main and (self.step % self.config.log_every == 0 or self.step == self.config.steps):
                    rate = (self.step - start_step) * self.config.batch_size / max(now - session_start, 1e-9)
                    self._log_progress(log, writer, bar, running, self.elapsed + (now - session_start), rate)
                if self.step < self.config.steps and self._checkpoint_due(now - last_checkpoint):
                    self.elapsed += now - session_start
                    cpu_now = time.process_time()
                    self.cpu_time += cpu_now - session_cpu
                    session_start, start_step, session_cpu = now, self.step, cpu_now
                    self.save_checkpoint()
                    last_checkpoint = now
        except FloatingPointError:
            raise  # the loss and the gradients are the ranks' averages: every rank raises here
        except BaseException:
            together = not self.replicas.distributed
            raise
        finally:
            self.elapsed += time.perf_counter() - session_start
            self.cpu_time += time.process_time() - session_cpu
            bar.close()
            if log is not None:
                log.close()
            if together:
                self.save_checkpoint()
        return {
            "steps": self.step,
            "wall_clock_s": round(self.elapsed, 1),
            # this rank's process (None where an earlier session's checkpoint did not keep it)
            "cpu_time_s": round(self.cpu_time, 1) if math.isfinite(self.cpu_time) else None,
            "samples_per_s": round(self.step * self.config.batch_size / max(self.elapsed, 1e-9)),
            "world_size": self.replicas.world_size,
        }

    def _checkpoint_due(self, since_last: float) -> bool:
        """Whether a checkpoint is due now: every ``checkpoint_every_steps`` steps (if set), or when
        ``checkpoint_minutes`` have passed since the last one (on any rank's clock, so that all
        ranks checkpoint together)."""
        every = self.config.checkpoint_every_steps
        due = bool(every) and self.step % every == 0
        return due or self.replicas.any(since_last > 60 * self.config.checkpoint_minutes)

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
