"""Checks of the closed-loop tools' arguments: each error names the argument it is about.

The simulator (:func:`filters.assurance.simulator.rollout`) and the falsifier
(:func:`filters.assurance.falsify.falsify`) take starts, parameters, a horizon and a step; both
check them here, so a bad call fails the same way whichever tool it went to. The commands'
``--model`` is resolved here too (:func:`model_from_arguments`).
"""

from __future__ import annotations

import argparse
import math
from typing import Any, NamedTuple

import numpy as np

from filters.model.query_checks import float_array
from filters.model.value_function import ValueFunction, load_value_function, resolve_model_dir

__all__ = [
    "MODEL_HELP",
    "LoopInputs",
    "check_loop_inputs",
    "float_array",
    "model_from_arguments",
    "positive_integer",
    "positive_number",
]

#: the help of the commands' ``--model``
MODEL_HELP = (
    "model folder (default: the scenario's shipped model; a scenario registered by a --plugin ships none, "
    "so pass the folder of a model trained for it)"
)


def model_from_arguments(parser: argparse.ArgumentParser, scenario: str, model: str | None) -> ValueFunction:
    """The model a command runs on: the ``--model`` folder, else the scenario's shipped model; a
    parser error, not a missing file, where the scenario ships none (a plugin's scenario)."""
    if model is None and not resolve_model_dir(scenario).is_dir():
        parser.error(
            f"scenario {scenario!r} has no shipped model (a scenario a --plugin registers ships none): pass "
            f"--model FOLDER, a model trained for it (python train_filter.py {scenario} --plugin MODULE)"
        )
    return load_value_function(model or scenario, expected_scenario=scenario)


class LoopInputs(NamedTuple):
    """Checked inputs of one batch of closed-loop rollouts."""

    #: the start states (N, n), float64
    states: np.ndarray
    #: the start parameters (N, p), float64 (a (p,) vector repeated per start)
    params: np.ndarray
    #: the episode length (s)
    horizon_s: float
    #: the Euler step (s)
    dt: float
    #: the number of steps, round(horizon_s / dt) ≥ 1
    steps: int


def positive_number(name: str, value: Any) -> float:
    """``value`` as a positive finite float, or an error that names the argument."""
    if isinstance(value, (bool, str, bytes)) or np.ndim(value) != 0:
        raise TypeError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return number


def positive_integer(name: str, value: Any, low: int = 1) -> int:
    """``value`` as an int ≥ ``low``, or an error that names the argument."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer ≥ {low}, got {value!r}")
    return int(value)


def check_loop_inputs(vf: Any, starts: Any, params: Any, horizon_s: Any, dt: Any) -> LoopInputs:
    """The starts (N, n) and their β ((N, p) or (p,)) in the trained range, and the time grid."""
    if not (hasattr(vf, "value_and_gradient") and hasattr(vf, "system")):
        raise TypeError(f"vf must be a filters.ValueFunction, got {vf!r}")
    system = vf.system
    n, p = system.state_dim, system.beta_dim
    states = float_array("starts", starts)
    if states.ndim != 2 or states.shape[1] != n or states.shape[0] == 0:
        raise ValueError(f"starts must have shape (N, {n}) ({', '.join(system.state_names)}), got {states.shape}")
    if not np.isfinite(states).all():
        raise ValueError("starts contain NaN or infinite values")
    beta = float_array("params", params)
    if beta.ndim == 1 and beta.shape == (p,):
        beta = np.broadcast_to(beta, (len(states), p))
    if beta.ndim != 2 or beta.shape != (len(states), p):
        raise ValueError(f"params must have shape ({p},) or ({len(states)}, {p}), got {beta.shape}")
    if not np.isfinite(beta).all():
        raise ValueError("params contain NaN or infinite values")
    outside = (beta < system.beta_low - 1e-9) | (beta > system.beta_high + 1e-9)
    if outside.any():
        column = int(np.argwhere(outside)[0, 1])
        raise ValueError(
            f"params: {system.beta_names[column]} lies outside the trained range "
            f"[{system.beta_low[column]:g}, {system.beta_high[column]:g}]"
        )
    horizon_s, dt = positive_number("horizon_s", horizon_s), positive_number("dt", dt)
    steps = int(round(horizon_s / dt))
    if steps < 1:
        raise ValueError(f"dt ({dt:g} s) must not exceed horizon_s ({horizon_s:g} s)")
    return LoopInputs(states, np.array(beta, dtype=np.float64), horizon_s, dt, steps)
