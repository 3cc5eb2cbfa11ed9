"""Counterexamples of a model against its own play, as training points.

The certificate (:mod:`filters.assurance.certificates`) rolls the model's optimal control against
its optimal disturbance out from sampled states, and its level δ is set by the worst states the
model accepts whose rollout contradicts it. This module collects such states, and along each
contradicted rollout the states it passes, every ``every`` steps, with each one's time-to-go
τ = T − t and the outcome still ahead of it, min over s ≥ t of l(x(s)): what the model's own play
reaches from there. A model that agrees with its own play has sign·V ≤ sign·(that outcome) at those
points (an avoid model does not promise more clearance than its play keeps, a reach model does not
claim a target its play misses); ``TrainConfig.counterexamples`` trains towards it with a hinge
(``filters.training.trainer``). The direction is the cautious one: V is lowered (avoid) or raised
(reach) only where the model's own play contradicts it.

For a reach-avoid problem (a constraint g) the outcome ahead of step k is that of a rollout begun
there, min over s ≥ k of max(l(x(s)), max over k ≤ r ≤ s of g(x(r))): the value at a state does not
depend on the constraint met before it. It is folded backwards, O_k = max(g_k, min(l_k, O_{k+1})),
and at the first step it is the certificate's outcome (:class:`filters.assurance.outcome.ClosedLoopOutcome`).
Seed the collection apart from the certificate's (seed 0), so that the
certificate that follows is judged on states the training never saw.

    python -m filters.assurance.counterexamples three_vehicle --model DIR --samples 100000 --seed 777 \
        --out counterexamples.npz
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.model_rollouts import accepted_but_contradicted, model_play_step, rollout_min_target
from filters.assurance.sampling import sample_domain
from filters.model.value_function import ValueFunction
from filters.training.counterexample_points import Counterexamples, file_sha256
from safe_envs.scenarios import scenario_names

__all__ = ["collect_counterexamples", "outcome_ahead", "played_paths"]


def collect_counterexamples(
    vf: ValueFunction,
    samples: int,
    seed: int,
    dt: float = 0.01,
    every: int = 10,
    after: float | None = None,
) -> Counterexamples:
    """The contradicted rollouts of ``samples`` uniform samples (states and β, generator ``seed``)
    under the model's own play, recorded every ``every`` steps at time-to-go above ``after``
    (default: the terminal model's horizon for a time-marched model, whose V the run cannot move
    below it, else 0). The rollouts are the certificate's (:func:`rollout_min_target`); the
    contradicted ones run once more, recording their path."""
    system = vf.system
    if every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    if after is None:
        after = vf.terminal_horizon or 0.0
    states, params = sample_domain(vf, samples, np.random.default_rng(seed))
    values = vf.value(states, params)
    outcome = rollout_min_target(vf, states, params, dt)
    contradicted = np.flatnonzero(accepted_but_contradicted(vf, values, outcome, 0.0))
    path, times, ahead = played_paths(vf, states[contradicted], params[contradicted], vf.horizon, dt)
    keep = np.arange(0, len(times), every)
    keep = keep[times[keep] > after]
    count, recorded = len(contradicted), len(keep)
    return Counterexamples(
        state=path[:, keep].reshape(count * recorded, system.state_dim),
        tau=np.tile(times[keep], count),
        params=np.repeat(params[contradicted], recorded, axis=0),
        bound=ahead[:, keep].reshape(-1),
        start=np.repeat(contradicted, recorded),
    )


def played_paths(
    vf: ValueFunction, states: np.ndarray, params: np.ndarray, tau: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's own play from ``states`` at time-to-go ``tau`` with β held, for ``tau``: the path
    (B, K + 1, n), each step's time-to-go (K + 1,) and the outcome ahead of each step (B, K + 1).
    From τ = T these are the rollouts of :func:`rollout_min_target`, recorded."""
    steps = int(round(tau / dt))
    x = torch.as_tensor(states, dtype=torch.float32)
    beta = torch.as_tensor(params, dtype=torch.float32)
    path = [x]
    for k in range(steps):
        x = model_play_step(vf, x, beta, tau - k * dt, dt)
        path.append(x)
    states_along = torch.stack(path, dim=1)
    times = tau - dt * np.arange(steps + 1)
    return states_along.double().numpy(), times, outcome_ahead(vf.system, states_along, beta).numpy()


def outcome_ahead(system: Any, path: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
    """The outcome of the rest of each rollout from each of its steps (B, K + 1), for states ``path``
    (B, K + 1, n) under constant β ``params`` (B, p): min over s ≥ k of l, the reversed running
    minimum; with a constraint g, the backward fold O_k = max(g_k, min(l_k, O_{k+1}))."""
    count, length = path.shape[:2]
    flat = path.reshape(count * length, -1)
    repeated = params.repeat_interleave(length, dim=0)
    target = system.target(flat, repeated).reshape(count, length).double()
    if not system.has_constraint:
        return torch.flip(torch.cummin(torch.flip(target, [1]), dim=1).values, [1])
    constraint = system.constraint(flat, repeated).reshape(count, length).double()
    ahead = torch.empty_like(target)
    ahead[:, -1] = torch.maximum(target[:, -1], constraint[:, -1])
    for k in range(length - 2, -1, -1):
        ahead[:, k] = torch.maximum(constraint[:, k], torch.minimum(target[:, k], ahead[:, k + 1]))
    return ahead


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", choices=scenario_names(), help="a built-in scenario")
    parser.add_argument("--model", help=MODEL_HELP)
    parser.add_argument("--samples", type=int, default=100_000, help="uniform samples rolled out")
    parser.add_argument("--seed", type=int, default=777, help="their generator's seed (the certificate uses 0)")
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--every", type=int, default=10, help="record every this many steps of a rollout")
    parser.add_argument("--after", type=float, default=None, help="keep points with τ above this (s)")
    parser.add_argument("--out", required=True, help="the .npz to write")
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error(f"--samples must be >= 1, got {args.samples}")
    vf = model_from_arguments(parser, args.scenario, args.model)
    found = collect_counterexamples(vf, args.samples, args.seed, args.dt, args.every, args.after)
    path = found.save(args.out)
    starts = len(np.unique(found.start))
    print(
        f"{starts} contradicted rollouts of {args.samples:,} samples (seed {args.seed}); {len(found):,} points "
        f"written to {path} (sha256 {file_sha256(path)[:12]}…)"
    )


if __name__ == "__main__":
    main()
