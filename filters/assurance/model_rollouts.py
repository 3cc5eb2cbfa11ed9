"""Rollouts under the model's own optimal play, and how often they contradict its verdict.

A learned value function is checked against what its own policy achieves: each sampled state
and parameter is rolled out for the horizon with the true dynamics under the model's optimal
control (and, for games, the model's optimal disturbance), and the outcome
(:mod:`filters.assurance.outcome`) is compared with the model's verdict. For an avoid problem a
*violation* is a state the model calls safe (V > level) whose rollout enters the target; for a
reach problem, a state the model calls reachable (V < level) whose rollout misses the target.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from filters.assurance.backend import Backend, using_backend
from filters.assurance.outcome import ClosedLoopOutcome
from filters.assurance.sampling import sample_domain
from filters.guard.convention import rollout_contradicts
from filters.model.value_function import ValueFunction

__all__ = ["ROLLOUT_CHUNK", "accepted_but_contradicted", "model_play_step", "rollout_min_target", "rollout_validation"]


#: samples per chunk of the model-play rollouts (one batch of tensors; one task on a backend)
ROLLOUT_CHUNK = 32_768


def rollout_min_target(
    vf: ValueFunction,
    states: np.ndarray,
    params: np.ndarray,
    dt: float = 0.005,
    chunk: int = ROLLOUT_CHUNK,
    *,
    backend: str | Backend | None = None,
    progress: bool = False,
) -> np.ndarray:
    """The closed-loop outcome (the lowest l, the constraint carried along) over the horizon under the
    model's optimal inputs, per sample (N,).

    The inputs use the time-to-go left (τ = T − t), as the finite-horizon game prescribes. The
    samples run in chunks of ``chunk`` on ``backend`` (:mod:`filters.assurance.backend`; default in
    this process); ``progress``: a bar over the rollouts.
    """
    chunks = [(states[start : start + chunk], params[start : start + chunk]) for start in range(0, len(states), chunk)]
    with using_backend(backend) as runner:
        parts = runner.map(
            _min_target_chunk,
            vf,
            dt,
            chunks,
            sizes=[len(part) for part, _ in chunks],
            desc="rollouts" if progress else None,
            unit="rollout",
        )
    return np.concatenate(parts) if parts else np.empty(0)


def _min_target_chunk(vf: ValueFunction, dt: float, chunk: tuple[Any, Any]) -> np.ndarray:
    """The outcomes of one chunk of samples (states, params) under the model's optimal play."""
    system = vf.system
    steps = int(round(vf.horizon / dt))
    x = torch.as_tensor(chunk[0], dtype=torch.float32)
    beta = torch.as_tensor(chunk[1], dtype=torch.float32)
    outcome = ClosedLoopOutcome(system)
    outcome.observe(x, beta)
    for k in range(steps):
        x = model_play_step(vf, x, beta, vf.horizon - k * dt, dt)
        outcome.observe(x, beta)
    return outcome.lowest.double().numpy()


def model_play_step(vf: ValueFunction, x: torch.Tensor, beta: torch.Tensor, tau: float, dt: float) -> torch.Tensor:
    """One step of the model's own play from states ``x`` (B, n) at time-to-go ``tau``: its optimal
    control (and disturbance, for games) from ∇V there, one Euler step of ``dt``."""
    system = vf.system
    times = torch.full((len(x),), tau, dtype=torch.float32)
    _, gradient = vf.value_and_gradient_tensors(system.wrap_state(x), times, beta)
    control = system.optimal_control(x, gradient, beta)
    disturbance = system.optimal_disturbance(x, gradient, beta) if system.has_disturbance else None
    return system.euler_step(x, control, disturbance, beta, dt)


def accepted_but_contradicted(vf: ValueFunction, values: np.ndarray, outcome: np.ndarray, level: float) -> np.ndarray:
    """The violations: samples the model accepts at ``level`` (V > level for avoid, V < level for
    reach) whose rollout contradicts it (enters the target for avoid, misses it for reach)."""
    sign = vf.tube_sign
    return (sign * values > sign * level) & rollout_contradicts(sign, outcome)


def rollout_validation(
    vf: ValueFunction,
    samples: int,
    seed: int = 0,
    dt: float = 0.005,
    *,
    chunk: int = ROLLOUT_CHUNK,
    backend: str | Backend | None = None,
    progress: bool = False,
) -> dict[str, float]:
    """How often rollouts contradict the model's verdict (V vs 0): ``false_safe_rate`` among the
    states it accepts (safe for avoid, reachable for reach), ``false_unsafe_rate`` among the others.
    The samples are drawn here; their rollouts run on ``backend`` (see :func:`rollout_min_target`)."""
    rng = np.random.default_rng(seed)
    states, params = sample_domain(vf, samples, rng)
    values = vf.value(states, params)
    outcome = rollout_min_target(vf, states, params, dt, chunk, backend=backend, progress=progress)
    sign = vf.tube_sign
    accepted = sign * values > 0
    truly_good = ~rollout_contradicts(sign, outcome)
    return {
        "samples": samples,
        "dt": dt,
        "false_safe_rate": float(np.sum(accepted & ~truly_good) / max(1, accepted.sum())),
        "false_unsafe_rate": float(np.sum(~accepted & truly_good) / max(1, (~accepted).sum())),
        "accepted_fraction": float(accepted.mean()),
    }
