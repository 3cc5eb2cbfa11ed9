"""Self-supervised training of a parameter-conditioned value function on the HJI variational inequality.

Residual (time-to-go τ):  r = max(∂V/∂τ − H(x, ∇V; β), V − l(x; β)),  loss = mean |r|.
States, β and τ are sampled uniformly in their bounds; τ follows a curriculum that grows the
sampled range from 0 to the horizon, so the solution is learned outwards from the boundary
condition as dynamic programming would compute it.

Runs (``python train_filter.py SCENARIO [options]``, see :func:`main`) keep their checkpoint and
``losses.csv`` in ``RUN_DIR`` (default ``runs/SCENARIO``) and write the model to ``--out``
(default ``RUN_DIR/model``); a folder that already holds a ``model.json`` (such as a shipped model
in ``trained_models/``) is only written with ``--overwrite``. ``--resume`` continues the
checkpoint's run exactly as it was configured: it refuses another scenario and any option that
would change the training (only the device, threads, progress bar and output paths may differ).
The checkpoint holds everything the next step depends on (weights, optimiser, random generators,
the residual-focus points), so a killed-and-resumed run ends with the same weights as an
uninterrupted one, bit for bit, on the same device and thread count.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from filters.cli import add_plugin_argument, load_plugins
from filters.model.file_format import (
    METADATA_FILE,
    check_system,
    load_network,
    network_description,
    read_metadata,
    save_model,
    stored_description,
)
from filters.model.network import ValueNetwork
from safe_envs.scenarios import get_scenario, get_system, scenario_names
from safe_envs.systems import ControlAffineSystem


@dataclass
class TrainConfig:
    """Everything that determines a training run; stored in the checkpoint and the model's JSON."""

    scenario: str
    hidden_width: int = 256
    hidden_layers: int = 3
    omega0: float = 30.0
    value_scale: float = 1.0
    # "system" (or another of system.network_encodings): the network reads system.network_params(β, ·)
    param_encoding: str = "raw"
    # the first layer reads the states the system names in state_origins measured from their
    # parameter (folded into a plain network on export, so inference is unchanged)
    relative_inputs: bool = False
    steps: int = 20_000
    curriculum_fraction: float = 0.6
    batch_size: int = 8192
    learning_rate: float = 2e-4
    final_learning_rate: float = 1e-5
    # grow the learning rate linearly from 0 over this many steps: Adam's first updates, before its
    # moments settle, are as large as the learning rate in every weight, which a warm start undoes
    warmup_steps: int = 0
    focus_fraction: float = 0.0
    focus_noise: float = 0.03
    # sample β from its range widened by this fraction of its width on each side, and τ up to
    # (1 + horizon_margin)·T: a network fits worst at the edges of what it saw, and the filter
    # queries τ = T and the β extremes. Only for systems whose dynamics hold beyond the β range.
    param_margin: float | list[float] = 0.0  # one number, or one per parameter
    horizon_margin: float = 0.0
    # draw this fraction of the uniform samples from where V(x, 0; β) = l ≤ near_target_level
    # (rejection from the uniform box): where the tube lives when it is a small part of the box,
    # as the human's forward reachable tube is (|p − p_H| ≤ r0 + v T)
    near_target_fraction: float = 0.0
    near_target_level: float = 0.0
    # draw this fraction of β uniformly over what the network reads (system.network_params),
    # mapped back by system.params_from_network: the human's arc width w(b) changes from 2.0 to
    # 0.8 rad between b = 0.85 and 0.95, which uniform b covers with 8 % of its samples
    encoded_param_fraction: float = 0.0
    # draw this fraction of the batch with the state uniform in near_state_box ([low, high], each a
    # state) and β where l ≤ near_target_level: a small region whose front needs more samples than
    # its share of the box gives it (the human's goal, where the arc's centre turns round a
    # singular point)
    near_state_fraction: float = 0.0
    near_state_box: list = field(default_factory=list)
    # the same samples may also be held to a box of β ([low, high] in the system's own β, cut to
    # the sampled range) and to τ ≤ near_tau_max (0: the whole sampled range): where an error is
    # born early in τ at a few β (the human's arc at w ≈ 90°, b ≈ 0.9) and is then carried along
    near_param_box: list = field(default_factory=list)
    near_tau_max: float = 0.0
    # a model folder whose weights start the run (fine-tuning a finished model with a new
    # schedule); it must be of this scenario, system description and network shape, except that a
    # wider hidden_width grows the model into the run's width (the same V to start: ValueNetwork.widened)
    init_from: str = ""
    loss: str = "l1"
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    checkpoint_minutes: float = 3.0
    checkpoint_every_steps: int = 0  # also checkpoint every this many steps (0: only by the clock)
    log_every: int = 50
    # constants of the system that differ from the code's defaults (a variant, e.g. the rocket's
    # ground_avoidance); the model's JSON records them, and loading needs the code to agree
    system_constants: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept with the run

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError, naming the field and its value, for a setting no run can use."""

        def fail(name: str, requirement: str) -> None:
            raise ValueError(f"training option {name} must be {requirement}, got {getattr(self, name)!r}")

        def number(name: str) -> float:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                fail(name, "a number")
            return value

        def integer(name: str, minimum: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                fail(name, f"an integer >= {minimum}")

        if not isinstance(self.scenario, str) or not self.scenario:
            fail("scenario", "a scenario name")
        for name in ("hidden_width", "hidden_layers", "steps", "batch_size", "log_every"):
            integer(name, 1)
        for name in ("threads", "checkpoint_every_steps", "warmup_steps"):
            integer(name, 0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            fail("seed", "an integer")
        for name in ("omega0", "value_scale", "learning_rate", "final_learning_rate"):
            if not (math.isfinite(number(name)) and number(name) > 0):
                fail(name, "finite and > 0")
        if not 0 < number("curriculum_fraction") <= 1:
            fail("curriculum_fraction", "in (0, 1]")
        if not 0 <= number("focus_fraction") < 1:
            fail("focus_fraction", "in [0, 1)")
        if not (math.isfinite(number("focus_noise")) and number("focus_noise") >= 0):
            fail("focus_noise", "finite and >= 0")
        if not 0 <= number("horizon_margin") <= 0.5:
            fail("horizon_margin", "in [0, 0.5]")
        margins = self.param_margin if isinstance(self.param_margin, (list, tuple)) else [self.param_margin]
        if not all(isinstance(m, (int, float)) and not isinstance(m, bool) and 0 <= m <= 0.5 for m in margins):
            fail("param_margin", "in [0, 0.5], or a list of such numbers (one per parameter)")
        if not 0 <= number("near_target_fraction") < 1:
            fail("near_target_fraction", "in [0, 1)")
        if not 0 <= number("near_state_fraction") < 1 - number("near_target_fraction"):
            fail("near_state_fraction", "in [0, 1 − near_target_fraction)")
        if not isinstance(self.near_state_box, (list, tuple)):
            fail("near_state_box", "a list [low, high] of two states")
        if not isinstance(self.near_param_box, (list, tuple)) or len(self.near_param_box) not in (0, 2):
            fail("near_param_box", "a list [low, high] of two parameter vectors (or empty)")
        if not (math.isfinite(number("near_tau_max")) and number("near_tau_max") >= 0):
            fail("near_tau_max", "finite and >= 0")
        if self.near_state_fraction:
            if len(self.near_state_box) not in (0, 2):
                fail("near_state_box", "[low, high], two states")
            if not (self.near_state_box or self.near_param_box or self.near_tau_max > 0):
                fail(
                    "near_state_box",
                    "[low, high], two states, when near_state_fraction > 0 (or name near_param_box or near_tau_max)",
                )
        if not 0 <= number("encoded_param_fraction") <= 1:
            fail("encoded_param_fraction", "in [0, 1]")
        if not isinstance(self.relative_inputs, bool):
            fail("relative_inputs", "true or false")
        if not math.isfinite(number("near_target_level")):
            fail("near_target_level", "finite")
        if not number("checkpoint_minutes") > 0:
            fail("checkpoint_minutes", "> 0")
        if not isinstance(self.param_encoding, str) or not self.param_encoding:
            fail("param_encoding", "'raw' or one of the system's network_encodings")
        if self.loss not in ("l1", "l2"):
            fail("loss", "'l1' or 'l2'")
        if not isinstance(self.device, str) or not self.device:
            fail("device", "a torch device name such as 'cpu' or 'cuda'")
        if not isinstance(self.extra, dict):
            fail("extra", "a dict")
        if not isinstance(self.init_from, str):
            fail("init_from", "a model folder (a string; empty for random weights)")
        if not isinstance(self.system_constants, dict):
            fail("system_constants", "a dict of the system's constants")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        if not isinstance(values, dict):
            raise ValueError(f"training options must be a mapping of TrainConfig fields, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown training options: {sorted(unknown)}")
        if "scenario" not in values:
            raise ValueError("training options must name the scenario")
        return cls(**values)


# Settings of a session, not of the run: a resumed run may change these and still be the same run.
SESSION_FIELDS = ("device", "threads", "checkpoint_minutes", "checkpoint_every_steps", "log_every")


def system_for(config: TrainConfig) -> ControlAffineSystem:
    """The scenario's system, with the configuration's ``system_constants`` in place of the defaults."""
    system = get_system(config.scenario)
    if not config.system_constants:
        return system
    known = {f.name for f in dataclasses.fields(system)} if dataclasses.is_dataclass(system) else set()
    unknown = sorted(set(config.system_constants) - known)
    if unknown:
        raise ValueError(f"training option system_constants names {unknown}, not constants of {config.scenario}")
    return dataclasses.replace(system, **config.system_constants)


def build_network(system: ControlAffineSystem, config: TrainConfig) -> ValueNetwork:
    """The network a configuration describes."""
    return ValueNetwork(
        system,
        config.hidden_width,
        config.hidden_layers,
        config.omega0,
        config.value_scale,
        config.param_encoding,
        relative_inputs=config.relative_inputs,
    )


def sample_uniform(low: np.ndarray, high: np.ndarray, count: int, generator: torch.Generator, device) -> torch.Tensor:
    """Uniform samples in a box, shape (count, len(low))."""
    low_t = torch.tensor(np.asarray(low), dtype=torch.float32, device=device)
    high_t = torch.tensor(np.asarray(high), dtype=torch.float32, device=device)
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
    if system.has_constraint:  # reach-avoid: V never falls below the constraint g
        residual = torch.minimum(residual, value - system.constraint(state, params))
    return residual, value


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


def atomic_torch_save(payload: dict, path: Path) -> None:
    """Write a checkpoint so that a kill mid-write never leaves a corrupt file behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as handle:
        torch.save(payload, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(partial, path)


CHECKPOINT_KEYS = ("config", "step", "elapsed", "model", "optimizer", "generator", "torch_rng")
LOG_HEADER = ["step", "loss", "learning_rate", "tau_max", "elapsed_s", "samples_per_s"]


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint's contents, on the CPU, loaded with ``weights_only=True`` (nothing is unpickled).

    Raises FileNotFoundError where there is none and ValueError, naming the file, where it is
    truncated, corrupt or not a training checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint to resume from at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated zip, garbage, pickled objects: all unreadable here
        raise ValueError(f"checkpoint {path} is corrupt or unreadable: {error}") from error
    if not isinstance(payload, dict) or not isinstance(payload.get("config"), dict):
        raise ValueError(f"checkpoint {path} is corrupt or not a training checkpoint")
    missing = [key for key in CHECKPOINT_KEYS if key not in payload]
    if missing:
        raise ValueError(f"checkpoint {path} is corrupt or not a training checkpoint: it lacks {missing}")
    focus = payload.get("focus")
    if focus is not None and not (
        isinstance(focus, (list, tuple)) and len(focus) == 3 and all(isinstance(t, torch.Tensor) for t in focus)
    ):
        raise ValueError(f"checkpoint {path} is corrupt: its residual-focus points are not three tensors")
    return payload


def _trim_log(path: Path, step: int) -> None:
    """Keep only the complete rows of ``losses.csv`` up to ``step`` (what a resumed run will not redo)."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    kept = [LOG_HEADER]
    for row in rows[1:]:
        try:
            if len(row) == len(LOG_HEADER) and int(row[0]) <= step:
                kept.append(row)
        except ValueError:
            continue  # a row cut short by a kill
    partial = path.with_name(path.name + ".partial")
    with open(partial, "w", newline="") as handle:
        csv.writer(handle).writerows(kept)
    os.replace(partial, path)


class Trainer:
    """Trains one scenario's value network; resumable from ``run_dir/checkpoint.pt``."""

    def __init__(self, config: TrainConfig, run_dir: str | Path):
        config.validate()  # again: the fields may have been changed since it was made
        self.config = config
        self.run_dir = Path(run_dir)
        self.system = system_for(config)
        self.param_sampling_bounds  # noqa: B018  (fails here, not mid-run, on a margin per parameter of the wrong length)
        self.near_state_bounds  # noqa: B018  (the same for a box of the wrong shape)
        self.near_param_bounds  # noqa: B018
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
        self.parent: dict[str, Any] | None = None  # what init_from's model records of its training

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    def learning_rate(self, step: int) -> float:
        """Cosine decay from the initial to the final learning rate, after ``warmup_steps`` of linear growth."""
        progress = min(1.0, step / max(1, self.config.steps))
        low, high = self.config.final_learning_rate, self.config.learning_rate
        rate = low + 0.5 * (high - low) * (1 + math.cos(math.pi * progress))
        warmup = self.config.warmup_steps
        return rate * min(1.0, (step + 1) / warmup) if warmup else rate

    def tau_max(self, step: int) -> float:
        """Upper end of the sampled time-to-go: grows linearly to (1 + horizon_margin)·T, then stays."""
        curriculum = max(1, int(self.config.curriculum_fraction * self.config.steps))
        return self.system.horizon * (1 + self.config.horizon_margin) * min(1.0, (step + 1) / curriculum)

    @property
    def param_sampling_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The β range training samples from: the system's, widened by ``param_margin``."""
        low, high = np.asarray(self.system.param_low, float), np.asarray(self.system.param_high, float)
        margin = np.asarray(self.config.param_margin, float)
        if margin.ndim and margin.shape != low.shape:
            raise ValueError(
                f"training option param_margin has {margin.size} entries; {self.system.name} has "
                f"{low.size} parameters {self.system.param_names}"
            )
        widening = margin * (high - low)
        return low - widening, high + widening

    @property
    def near_state_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The box of states ``near_state_fraction`` draws from, cut to the state box (None: none)."""
        if not self.config.near_state_fraction:
            return None
        state_box = np.asarray(self.system.state_low, float), np.asarray(self.system.state_high, float)
        return self._option_box("near_state_box", state_box, self.system.state_names, "the state box")

    @property
    def near_param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The β box the ``near_state_fraction`` samples draw from: ``near_param_box`` cut to the sampled range."""
        return self._option_box("near_param_box", self.param_sampling_bounds, self.system.param_names, "the β range")

    def _option_box(
        self, name: str, outer: tuple[np.ndarray, np.ndarray], names: tuple[str, ...], outer_name: str
    ) -> tuple[np.ndarray, np.ndarray]:
        """The configured [low, high] box ``name`` cut to ``outer`` (``outer`` itself when the box is
        empty); a box of the wrong shape, or one that misses ``outer``, is refused by name."""
        box = getattr(self.config, name)
        if not box:
            return outer
        low, high = (np.asarray(bound, float) for bound in box)
        if low.shape != outer[0].shape or high.shape != outer[0].shape:
            raise ValueError(
                f"training option {name} must be [low, high] with {len(outer[0])} entries each ({names}), got {box!r}"
            )
        low, high = np.maximum(low, outer[0]), np.minimum(high, outer[1])
        if not np.all(low < high):
            raise ValueError(f"training option {name} {box!r} misses {outer_name}")
        return low, high

    def _sample_near_target(
        self,
        count: int,
        param_low: np.ndarray,
        param_high: np.ndarray,
        state_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        """``count`` uniform (state, β) pairs conditioned on l(x; β) ≤ near_target_level (states
        from ``state_bounds``, the whole state box by default)."""
        state_low, state_high = state_bounds or (self.system.state_low, self.system.state_high)
        states, params, found, drawn = [], [], 0, 0
        while found < count:
            state = sample_uniform(state_low, state_high, 4 * count, self.generator, self.device)
            param = self._sample_params(4 * count, param_low, param_high)
            keep = self.system.terminal_value(state, param) <= self.config.near_target_level
            # the share of β drawn even in the network's reading comes from the whole range: hold it to the box
            low_t, high_t = (
                torch.as_tensor(bound, dtype=param.dtype, device=param.device) for bound in (param_low, param_high)
            )
            keep &= ((param >= low_t) & (param <= high_t)).all(dim=-1)
            states.append(state[keep])
            params.append(param[keep])
            found, drawn = found + int(keep.sum()), drawn + 4 * count
            if drawn > 1000 * count and found < count:
                raise RuntimeError(
                    f"near-target sampling accepted {found} of {drawn} draws: l <= "
                    f"{self.config.near_target_level} is too small a part of the box; raise near_target_level"
                )
        return torch.cat(states)[:count], torch.cat(params)[:count]

    def _sample_params(self, count: int, param_low: np.ndarray, param_high: np.ndarray) -> torch.Tensor:
        """β uniform over the (widened) box, ``encoded_param_fraction`` of it uniform over the
        network's reading of β instead (over the unwidened range: beyond it the reading is clipped)."""
        params = sample_uniform(param_low, param_high, count, self.generator, self.device)
        encoded = int(round(self.config.encoded_param_fraction * count))
        if encoded:
            bounds = np.asarray(self.system.network_param_bounds, float)  # the leading ("system") features
            readings = sample_uniform(bounds[:, 0], bounds[:, 1], encoded, self.generator, self.device)
            params[:encoded] = self.system.params_from_network(readings)
        return params

    def sample_batch(self, step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Uniform samples, plus (with ``focus_fraction``) jittered copies of the last batch's
        points of largest residual, where the fit is worst (residual-based adaptive refinement)."""
        n = self.config.batch_size
        n_focus = int(self.config.focus_fraction * n) if self._focus is not None else 0
        state = sample_uniform(self.system.state_low, self.system.state_high, n - n_focus, self.generator, self.device)
        param_low, param_high = self.param_sampling_bounds
        params = self._sample_params(n - n_focus, param_low, param_high)
        n_near = int(self.config.near_target_fraction * (n - n_focus))
        if n_near:
            state[:n_near], params[:n_near] = self._sample_near_target(n_near, param_low, param_high)
        n_near_state = int(self.config.near_state_fraction * (n - n_focus))
        if n_near_state:
            near = slice(n_near, n_near + n_near_state)
            state[near], params[near] = self._sample_near_target(
                n_near_state, *self.near_param_bounds, self.near_state_bounds
            )
        tau = torch.rand(n - n_focus, generator=self.generator, device=self.device) * self.tau_max(step)
        if n_near_state and self.config.near_tau_max:
            tau[near] *= min(1.0, self.config.near_tau_max / self.tau_max(step))
        if n_focus:
            focus_state, focus_tau, focus_params = (t[:n_focus] for t in self._focus)
            state = torch.cat([state, self._jitter(focus_state, self.system.state_low, self.system.state_high)])
            params = torch.cat([params, self._jitter(focus_params, param_low, param_high)])
            spread = self.config.focus_noise * self.system.horizon
            noise = torch.randn(n_focus, generator=self.generator, device=self.device) * spread
            tau = torch.cat([tau, (focus_tau + noise).clamp(0.0, self.tau_max(step))])
        return state, tau, params

    def _jitter(self, points: torch.Tensor, low: np.ndarray, high: np.ndarray) -> torch.Tensor:
        low_t = torch.tensor(np.asarray(low), dtype=points.dtype, device=points.device)
        high_t = torch.tensor(np.asarray(high), dtype=points.dtype, device=points.device)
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

    def initialise_from_model(self, directory: str | Path) -> dict[str, Any]:
        """Start from a saved model's weights (safetensors, hash-checked); returns what it records of
        its own training, kept as ``self.parent`` for the exported JSON.

        Refuses a model of another scenario, system description (constants included) or network
        shape, naming what differs; a model narrower than the run is grown into its width
        (:meth:`ValueNetwork.widened`, the same V to start), which the parent records.
        """
        directory = Path(directory)
        metadata = read_metadata(directory)
        if metadata.get("scenario") != self.system.name:
            raise ValueError(
                f"init_from {directory}: the model is of {metadata.get('scenario')!r}, the run of {self.system.name!r}"
            )
        check_system(metadata, self.system, directory)
        mine = network_description(self.network)
        theirs = stored_description(metadata.get("network", {}))
        differing = sorted(k for k in mine if k != "formula" and theirs.get(k) != mine[k])
        # a wider run grows the model (ValueNetwork.widened: the same V, new units at zero)
        narrower = isinstance(theirs.get("hidden_width"), int) and theirs["hidden_width"] < mine["hidden_width"]
        if narrower:
            differing.remove("hidden_width")
        if differing:
            raise ValueError(
                f"init_from {directory}: the network differs from the run's in "
                + ", ".join(f"{k} ({theirs.get(k)!r} there, {mine[k]!r} here)" for k in differing)
                + " (only a wider hidden_width than the model's can be grown into)"
            )
        loaded = load_network(directory, metadata, self.system).to(self.device)
        if narrower:
            loaded = loaded.widened(self.network.hidden_width)
        self.network.load_folded(loaded)
        training = metadata.get("training", {})
        self.parent = {
            "path": str(directory),
            "weights_sha256": metadata.get("weights_sha256"),
            "steps": training.get("steps"),
            "wall_clock_s": training.get("wall_clock_s"),
            "parent": metadata.get("initialised_from"),
        }
        if narrower:
            self.parent["widened_from_hidden_width"] = theirs["hidden_width"]
        return self.parent

    # ----- checkpoints ------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        atomic_torch_save(
            {
                "config": dataclasses.asdict(self.config),
                "system": json.loads(json.dumps(self.system.describe())),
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
        :data:`SESSION_FIELDS`, so that the resumed run is the run the checkpoint began.
        """
        path = self.checkpoint_path
        if payload is None:
            payload = read_checkpoint(path)
        try:
            saved = TrainConfig.from_dict(payload["config"])
        except (TypeError, ValueError) as error:
            raise ValueError(f"checkpoint {path} holds an invalid configuration: {error}") from error
        differences = [
            f"{f.name}={getattr(saved, f.name)!r} (the run asks for {getattr(self.config, f.name)!r})"
            for f in dataclasses.fields(TrainConfig)
            if f.name not in SESSION_FIELDS and getattr(saved, f.name) != getattr(self.config, f.name)
        ]
        if differences:
            raise ValueError(f"checkpoint {path} is of another run: it has " + ", ".join(differences))
        recorded = payload.get("system")
        current = json.loads(json.dumps(self.system.describe()))
        if recorded is not None and recorded != current:
            changed = sorted(
                key
                for key in set(recorded) | set(current)
                if key != "constants" and recorded.get(key) != current.get(key)
            ) + sorted(
                f"constant {name}"
                for name in set(recorded.get("constants", {})) | set(current["constants"])
                if recorded.get("constants", {}).get(name) != current["constants"].get(name)
            )
            raise ValueError(
                f"checkpoint {path} was trained on another description of {self.system.name}: {', '.join(changed)} "
                "differ from this code's"
            )
        try:
            self.network.load_state_dict(payload["model"])
            self.optimizer.load_state_dict(payload["optimizer"])
            self.generator.set_state(payload["generator"])
            torch.set_rng_state(payload["torch_rng"])
        except (RuntimeError, TypeError, ValueError, KeyError) as error:
            raise ValueError(
                f"checkpoint {path} does not fit this trainer (written on another device "
                f"than {self.config.device!r}?): {error}"
            ) from error
        focus = payload.get("focus")
        self._focus = None if focus is None else tuple(t.to(self.device) for t in focus)
        self.step = int(payload["step"])
        self.elapsed = float(payload["elapsed"])
        parent = payload.get("parent")
        self.parent = json.loads(parent) if isinstance(parent, str) else None

    # ----- the loop ---------------------------------------------------------------------
    def train(self, progress: bool = True) -> dict[str, float]:
        """Run to ``config.steps``, checkpointing every ``checkpoint_minutes`` (and every
        ``checkpoint_every_steps``, if set) and at the end; returns throughput figures."""
        from tqdm import tqdm

        if self.step == 0 and self.config.init_from and self.parent is None:
            self.initialise_from_model(self.config.init_from)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.run_dir / "losses.csv"
        new_log = not log_path.exists() or self.step == 0
        if not new_log:
            _trim_log(log_path, self.step)  # rows past the checkpoint were logged by the killed session
        log = open(log_path, "w" if new_log else "a", newline="")
        writer = csv.writer(log)
        if new_log:
            writer.writerow(LOG_HEADER)
        every = self.config.checkpoint_every_steps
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
                due = bool(every) and self.step % every == 0
                late = now - last_checkpoint > 60 * self.config.checkpoint_minutes
                if self.step < self.config.steps and (due or late):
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


def default_config(scenario: str, **overrides: Any) -> TrainConfig:
    """The scenario's default recipe (its spec's ``train_defaults``) with overrides applied."""
    defaults = dict(get_scenario(scenario).train_defaults)  # fails early on an unknown name
    return TrainConfig.from_dict({"scenario": scenario, **defaults, **overrides})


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
        "validation": {"residual": _residual_summary(trainer)},
    }
    return save_model(out_dir, network, metadata)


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
)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python train_filter.py SCENARIO [options]``; see ``--help``."""
    import argparse

    parser = argparse.ArgumentParser(
        description="Train a parameter-conditioned value function (DeepReach).",
        epilog=(
            "The checkpoint and losses.csv go to RUN_DIR, the model to OUT (default RUN_DIR/model); "
            f"a folder that already holds a {METADATA_FILE}, such as a shipped model in trained_models/, "
            "is only written with --overwrite. --resume continues the run in RUN_DIR as its checkpoint "
            "configured it: the scenario must match, and of the options only --device, --threads, "
            "--no-progress, --run-dir, --out and --overwrite may differ from the checkpoint's."
        ),
    )
    load_plugins(argv)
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
    parser.add_argument("--threads", type=int, help="torch CPU threads (0: torch's default)")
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
    args = parser.parse_args(argv)

    run_dir = Path(args.run_dir or Path("runs") / args.scenario)
    out_dir = Path(args.out) if args.out else run_dir / "model"
    checkpoint = run_dir / "checkpoint.pt"

    from_file: dict[str, Any] = {}
    if args.config:
        try:
            from_file = json.loads(Path(args.config).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            parser.error(f"--config {args.config}: {error}")
        if not isinstance(from_file, dict):
            parser.error(f"--config {args.config}: expected a JSON object of TrainConfig fields")
        unknown = set(from_file) - {f.name for f in dataclasses.fields(TrainConfig)}
        if unknown:
            parser.error(f"--config {args.config}: unknown training options {sorted(unknown)}")
        if from_file.pop("scenario", args.scenario) != args.scenario:
            parser.error(f"--config {args.config} is for another scenario than {args.scenario!r}")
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
    overrides = {**from_file, **from_flags}

    payload = None
    if args.resume:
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
            f"{value!r} (the checkpoint has {saved.get(name)!r})"
            for name, value in overrides.items()
            if name not in SESSION_FIELDS and saved.get(name) != value
        ]
        if changes:
            parser.error(
                f"--resume continues the run in {run_dir} as its checkpoint configured it, but "
                + ", ".join(changes)
                + " would change that training; leave them out, or start a new run in another --run-dir"
            )
        values = {**saved, **{name: value for name, value in overrides.items() if name in SESSION_FIELDS}}
        try:
            config = TrainConfig.from_dict(values)
        except (TypeError, ValueError) as error:
            parser.error(f"--resume: checkpoint {checkpoint} holds an invalid configuration: {error}")
    else:
        if checkpoint.exists():
            parser.error(f"{checkpoint} exists: pass --resume to continue it or another --run-dir")
        try:
            config = default_config(args.scenario, **overrides)
        except (TypeError, ValueError) as error:
            parser.error(str(error))
    if out_dir.exists() and not out_dir.is_dir():
        parser.error(f"--out {out_dir} is a file, not a folder")
    if (out_dir / METADATA_FILE).exists() and not args.overwrite:
        parser.error(
            f"{out_dir} already holds a model ({METADATA_FILE}): pass --overwrite to replace it, "
            "or another --out (the default is RUN_DIR/model)"
        )
    if config.device == "cuda" and not torch.cuda.is_available():
        parser.error("device 'cuda' asked for, but torch sees no CUDA device (pass --device cpu)")
    trainer = Trainer(config, run_dir)
    if payload is not None:
        try:
            trainer.load_checkpoint(payload)
        except ValueError as error:
            parser.error(f"--resume: {error}")
        print(f"resumed {run_dir} at step {trainer.step}/{config.steps}")
    elif config.init_from:
        try:
            trainer.initialise_from_model(config.init_from)
        except (FileNotFoundError, ValueError) as error:
            parser.error(f"--init-from: {error}")
    summary = trainer.train(progress=not args.no_progress)
    out = export_model(trainer, out_dir, summary)
    print(
        f"trained {config.scenario}: {summary['steps']} steps in {summary['wall_clock_s']:.0f} s, "
        f"{summary['samples_per_s']:,} samples/s; model written to {out}"
    )
    return 0
