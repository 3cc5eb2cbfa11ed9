"""Counterexamples from falsified closed loops, as training points.

The closed-loop certificate (:func:`filters.assurance.certificates.certify_closed_loop`) flies a
random policy under the default filter from certified starts, against the falsifier's worst β
schedule or disturbance sequence. Along a loop it falsifies, the filter held every state inside
its level at the β of that moment, and the loop still failed: somewhere the model promised what
cannot be kept. The model-play counterexamples (:mod:`filters.assurance.counterexamples`) never
visit these states, since they start from the box and hold β fixed; this module collects them.

It replays each falsified loop (the falsifier's realised inputs, the same policy draws), records
its state every ``every`` steps, and from each such point (x_k, τ_k, β_k) rolls the model's own
play out for the time-to-go τ_k with β held at β_k. A point whose play contradicts the model
(:func:`~filters.assurance.model_rollouts.accepted_but_contradicted` at level 0) is a
counterexample, with the outcome its play reaches as the bound, and so is its play's path every
``every`` steps. A falsified loop with no contradicted point is one where the model's own play
keeps every promise and the filter's choices failed: the collection counts those apart
(``filter_only_loops``), since training V cannot mend them.

Seed the search apart from the certificate's (seed 0), so that the certificate that follows is
judged on starts the training never saw.

    python -m filters.assurance.closed_loop_counterexamples rocket_landing --model DIR --samples 2000 \\
        --seed 777 --out closed_loop_counterexamples.npz
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from filters.assurance.arguments import MODEL_HELP, model_from_arguments
from filters.assurance.certificates import closed_loop_level, falsify_certified_starts
from filters.assurance.counterexamples import played_paths
from filters.assurance.falsification_result import FalsificationResult
from filters.assurance.model_rollouts import accepted_but_contradicted
from filters.assurance.search import SearchSettings
from filters.assurance.simulator import CLOSED_LOOP_QUERY, make_closed_loop
from filters.model.value_function import ValueFunction
from filters.training.counterexample_points import Counterexamples, file_sha256
from safe_envs.scenarios import scenario_names

__all__ = ["ClosedLoopCollection", "collect_closed_loop_counterexamples", "replay_states", "points_along"]


@dataclass(frozen=True)
class ClosedLoopCollection:
    """What one collection found: the points, and how the falsified loops split."""

    points: Counterexamples
    #: starts flown, and those the falsifier failed
    starts: int
    falsified: int
    #: falsified loops with at least one contradicted point; the rest failed by the filter's choices
    contradicted_loops: int
    seconds: float

    @property
    def filter_only_loops(self) -> int:
        return self.falsified - self.contradicted_loops


def collect_closed_loop_counterexamples(
    vf: ValueFunction,
    samples: int,
    seed: int,
    *,
    level: float | None = None,
    horizon_s: float | None = None,
    dt: float = 0.01,
    play_dt: float = 0.005,
    every: int = 10,
    after: float | None = None,
    below: float | None = None,
    settings: SearchSettings | None = None,
) -> ClosedLoopCollection:
    """Fly ``samples`` certified starts (generator ``seed``) as the closed-loop certificate does, at
    ``level`` (default: the certified δ) for ``horizon_s`` (default: the model's horizon) at
    ``dt``, and collect the counterexamples along the loops the falsifier fails (module docstring).
    ``play_dt``: the model's play's step; ``after``: keep points with τ above it (default: the
    terminal model's horizon for a time-marched model, else 0); ``below``: and at most it (default:
    the horizon), e.g. the terminal's horizon to collect points for a terminal model.
    ``settings``: the falsifier's search (default: the certificate's, with ``seed``)."""
    begin = time.perf_counter()
    if samples < 1 or every < 1:
        raise ValueError(f"samples and every must be integers >= 1, got {samples!r} and {every!r}")
    level = closed_loop_level(vf, level)
    horizon_s = vf.horizon if horizon_s is None else float(horizon_s)
    after = (vf.terminal_horizon or 0.0) if after is None else float(after)
    below = vf.horizon if below is None else float(below)
    if not after < below:
        raise ValueError(f"after ({after:g} s) must lie below below ({below:g} s): no time-to-go is kept")
    settings = SearchSettings(seed=seed) if settings is None else settings
    result = falsify_certified_starts(vf, samples, level, settings, horizon_s=horizon_s, dt=dt)
    failed = np.flatnonzero(result.failed)
    states, betas, times = replay_states(vf, result, failed, level, settings.seed)
    points, loops = points_along(vf, states, betas, times, failed, play_dt, every, (after, below))
    seconds = round(time.perf_counter() - begin, 1)
    return ClosedLoopCollection(points, len(result.outcome), len(failed), loops, seconds)


def replay_states(
    vf: ValueFunction, result: FalsificationResult, rows: np.ndarray, level: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The states (R, steps + 1, n) and β (R, steps, p) along the falsifier's worst loops of starts
    ``rows``, replayed with their realised inputs and the same policy draws (keyed by start index),
    and the time-to-go (steps,) at which the filter queried V at each step (the countdown for a
    reach problem, else the model's horizon). Raises if a replay does not reach the outcome the
    search recorded."""
    system, sign = vf.system, vf.tube_sign
    steps = int(round(result.horizon_s / result.dt))
    schedule = result.betas is not None
    loop = make_closed_loop(
        vf, "random", "default", {"threshold": sign * level}, result.horizon_s, result.dt, steps, None, schedule
    )
    held = np.broadcast_to(result.params[rows][:, None], (len(rows), steps, system.beta_dim))
    scheduled = result.betas[rows] if schedule else held

    def params_at(step: int) -> np.ndarray:
        return np.ascontiguousarray(scheduled[:, min(step, steps - 1)])

    def disturbance_at(step: int, x: np.ndarray, beta: np.ndarray) -> np.ndarray | None:
        return None if result.disturbances is None else result.disturbances[rows, step]

    times = np.array([vf.horizon if loop.tau(step) is None else loop.tau(step) for step in range(steps)])
    if not len(rows):  # nothing falsified: no loop to replay
        return np.empty((0, steps + 1, system.state_dim)), np.empty((0, steps, system.beta_dim)), times
    noise = loop.policy_noise(rows, seed)
    simulated = loop.simulate(result.starts[rows], params_at, disturbance_at, noise, record_states=True)
    if not np.allclose(simulated.outcome, result.outcome[rows], rtol=0.0, atol=1e-6):
        worst = float(np.max(np.abs(simulated.outcome - result.outcome[rows])))
        raise RuntimeError(f"{system.name}: a replayed loop's outcome differs from the search's by {worst:.3g}")
    return simulated.state_history, simulated.betas, times


def points_along(
    vf: ValueFunction,
    states: np.ndarray,
    betas: np.ndarray,
    times: np.ndarray,
    starts: np.ndarray,
    play_dt: float,
    every: int,
    taus: tuple[float, float],
) -> tuple[Counterexamples, int]:
    """The contradicted points along closed loops (states (R, K + 1, n), β (R, K, p), the filter's
    time-to-go per step (K,); from start indices ``starts``) every ``every`` steps whose time-to-go
    lies in ``taus`` = (after, below], with their plays' paths, and how many loops hold one."""
    after, below = taus
    system, query = vf.system, vf.with_options(**CLOSED_LOOP_QUERY)
    parts: list[Counterexamples] = []
    contradicted_rows = np.zeros(len(states), dtype=bool)
    if not len(states):  # no loop: no point (and no play to roll out)
        return Counterexamples.joined(parts, system), 0
    for k in range(0, betas.shape[1], every):
        tau = float(times[k])
        if not after < tau <= below + 1e-9:
            continue
        x, beta = states[:, k], betas[:, k]
        path, play_times, ahead = played_paths(vf, x, beta, tau, play_dt)
        values = query.value(system.canonical_state(x), beta, horizon=tau)
        hit = np.flatnonzero(accepted_but_contradicted(vf, values, ahead[:, 0], 0.0))
        if not hit.size:
            continue
        contradicted_rows[hit] = True
        keep = np.arange(0, len(play_times), every)
        keep = keep[(play_times[keep] > after) & (play_times[keep] <= below + 1e-9)]
        count, recorded = len(hit), len(keep)
        parts.append(
            Counterexamples(
                state=path[hit][:, keep].reshape(count * recorded, system.state_dim),
                tau=np.tile(play_times[keep], count),
                params=np.repeat(beta[hit], recorded, axis=0),
                bound=ahead[hit][:, keep].reshape(-1),
                start=np.repeat(starts[hit], recorded),
            )
        )
    return Counterexamples.joined(parts, system), int(contradicted_rows.sum())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", choices=scenario_names(), help="a built-in scenario")
    parser.add_argument("--model", help=MODEL_HELP)
    parser.add_argument("--samples", type=int, default=2000, help="certified starts flown")
    parser.add_argument("--seed", type=int, default=777, help="the search's seed (the certificate uses 0)")
    parser.add_argument("--level", type=float, default=None, help="the filter's level (default: the certified δ)")
    parser.add_argument("--dt", type=float, default=0.01, help="the closed loop's step (s)")
    parser.add_argument("--play-dt", type=float, default=0.005, help="the model's play's step (s)")
    parser.add_argument("--every", type=int, default=10, help="record every this many steps")
    parser.add_argument("--after", type=float, default=None, help="keep points with τ above this (s)")
    parser.add_argument("--below", type=float, default=None, help="and τ at most this (s; default: the horizon)")
    parser.add_argument("--include", action="append", default=[], help="an earlier points file to add (repeatable)")
    parser.add_argument("--out", required=True, help="the .npz to write")
    args = parser.parse_args(argv)
    if args.samples < 1 or args.every < 1:
        parser.error("--samples and --every must be >= 1")
    vf = model_from_arguments(parser, args.scenario, args.model)
    found = collect_closed_loop_counterexamples(
        vf,
        args.samples,
        args.seed,
        level=args.level,
        dt=args.dt,
        play_dt=args.play_dt,
        every=args.every,
        after=args.after,
        below=args.below,
    )
    earlier = [Counterexamples.load(path, vf.system) for path in args.include]
    points = Counterexamples.joined([found.points, *earlier], vf.system)
    path = points.save(args.out)
    print(
        f"{found.falsified} of {found.starts} certified starts falsified (seed {args.seed}); "
        f"{found.contradicted_loops} hold a contradicted point, {found.filter_only_loops} failed by the filter alone; "
        f"{len(found.points):,} points, {len(points):,} with {len(earlier)} earlier file(s), written to {path} "
        f"(sha256 {file_sha256(path)[:12]}…) in {found.seconds:.0f} s"
    )


if __name__ == "__main__":
    main()
