"""The settings of a training run (:class:`TrainConfig`), their checks, and what they build.

A run is defined by its :class:`TrainConfig`: it is stored in the checkpoint and in the model's
JSON, and every field but :data:`SESSION_FIELDS` must agree for a resumed run to be the same run
(the paths of :data:`RELOCATABLE_FIELDS` may differ where the files' contents agree).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from filters.model.file_format import load_terminal
from filters.model.network import ValueNetwork
from safe_envs.scenarios import get_scenario, get_system
from safe_envs.systems import ControlAffineSystem

# Settings of a session, not of the run: a resumed run may change these and still be the same run.
SESSION_FIELDS = ("device", "threads", "checkpoint_minutes", "checkpoint_every_steps", "log_every")
# Files the run reads whose contents the checkpoint holds by SHA-256: a resumed run may find them in
# another place (a terminal model moved into its marched model's folder), and is refused only where
# the contents differ (Trainer._check_same_run).
RELOCATABLE_FIELDS = ("terminal_model", "counterexamples")
# What a resumed run's configuration may set otherwise than its checkpoint's.
RESUME_MAY_SET = SESSION_FIELDS + RELOCATABLE_FIELDS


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
    # time-marching: a model folder of this scenario with a shorter horizon T1 (its constants that
    # set the horizon may differ, e.g. tube_horizon), whose V(x, T1) is this run's boundary value;
    # the run learns V on [T1, T] (T from system_constants) and its model answers by the terminal up to T1
    terminal_model: str = ""
    # counterexamples of the model's own play (filters.assurance.counterexamples, an .npz of points
    # with the outcome its play reaches from each): each step adds counterexample_weight times the
    # mean, over counterexample_batch of them, of relu(sign · (V − outcome)) to the loss, so that V
    # does not promise more than the model's own play keeps (0: none)
    counterexamples: str = ""
    counterexample_weight: float = 0.0
    counterexample_batch: int = 1024
    loss: str = "l1"
    seed: int = 0
    device: str = "cpu"
    threads: int = 0  # torch CPU threads; 0: trainer.default_threads (all cores but one)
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
        self._check_network_and_schedule()
        self._check_counterexamples()
        self._check_margins()
        self._check_near_samples()
        self._check_kinds()

    # The checks of validate, by group of fields, in the order validate runs them (the first
    # failure is the one reported).
    def _fail(self, name: str, requirement: str) -> None:
        raise ValueError(f"training option {name} must be {requirement}, got {getattr(self, name)!r}")

    def _number(self, name: str) -> float:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self._fail(name, "a number")
        return value

    def _integer(self, name: str, minimum: int) -> None:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            self._fail(name, f"an integer >= {minimum}")

    def _check_network_and_schedule(self) -> None:
        """The scenario, the sizes and counts, the seed, the network's scales and the learning rates."""
        fail, number, integer = self._fail, self._number, self._integer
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

    def _check_counterexamples(self) -> None:
        """The counterexamples file, its weight (> 0 exactly where a file is given) and batch."""
        fail, number = self._fail, self._number
        self._integer("counterexample_batch", 1)
        if not (math.isfinite(number("counterexample_weight")) and number("counterexample_weight") >= 0):
            fail("counterexample_weight", "finite and >= 0")
        if not isinstance(self.counterexamples, str):
            fail("counterexamples", "the path of a counterexamples file (filters.assurance.counterexamples)")
        if bool(self.counterexamples) != (self.counterexample_weight > 0):
            fail("counterexample_weight", "> 0 exactly where a counterexamples file is given")

    def _check_margins(self) -> None:
        """The residual focus and the margins that widen the sampled β and τ ranges."""
        fail, number = self._fail, self._number
        if not 0 <= number("focus_fraction") < 1:
            fail("focus_fraction", "in [0, 1)")
        if not (math.isfinite(number("focus_noise")) and number("focus_noise") >= 0):
            fail("focus_noise", "finite and >= 0")
        if not 0 <= number("horizon_margin") <= 0.5:
            fail("horizon_margin", "in [0, 0.5]")
        margins = self.param_margin if isinstance(self.param_margin, (list, tuple)) else [self.param_margin]
        if not all(isinstance(m, (int, float)) and not isinstance(m, bool) and 0 <= m <= 0.5 for m in margins):
            fail("param_margin", "in [0, 0.5], or a list of such numbers (one per parameter)")

    def _check_near_samples(self) -> None:
        """The fractions of the batch drawn near the target, in the near-state box and evenly in
        the network's β, and the boxes that hold them."""
        fail, number = self._fail, self._number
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

    def _check_kinds(self) -> None:
        """The remaining fields: flags, levels, names, folders and dicts of the right kind."""
        fail, number = self._fail, self._number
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
        if not isinstance(self.terminal_model, str):
            fail("terminal_model", "a model folder (a string; empty for the target l as the boundary value)")
        if not isinstance(self.system_constants, dict):
            fail("system_constants", "a dict of the system's constants")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The configuration ``values`` describe; ValueError for a non-mapping, an unknown field or no scenario."""
        if not isinstance(values, dict):
            raise ValueError(f"training options must be a mapping of TrainConfig fields, got {type(values).__name__}")
        unknown = unknown_fields(values)
        if unknown:
            raise ValueError(f"unknown training options: {unknown}")
        if "scenario" not in values:
            raise ValueError("training options must name the scenario")
        return cls(**values)


def unknown_fields(values: Mapping[str, Any]) -> list[str]:
    """The names in ``values`` that are not :class:`TrainConfig` fields, sorted."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return sorted(set(values) - known)


def default_config(scenario: str, **overrides: Any) -> TrainConfig:
    """The scenario's default recipe (its spec's ``train_defaults``) with overrides applied."""
    defaults = dict(get_scenario(scenario).train_defaults)  # fails early on an unknown name
    return TrainConfig.from_dict({"scenario": scenario, **defaults, **overrides})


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
    """The network a configuration describes (with its terminal model, loaded and hash-noted,
    where ``terminal_model`` names one)."""
    terminal = load_terminal(config.terminal_model, system) if config.terminal_model else None
    return ValueNetwork(
        system,
        config.hidden_width,
        config.hidden_layers,
        config.omega0,
        config.value_scale,
        config.param_encoding,
        relative_inputs=config.relative_inputs,
        terminal=terminal,
    )
