"""The falsifier's search from one chunk of starts (:func:`filters.assurance.falsify.falsify`):
every round of the cross-entropy search, the candidates' inputs to the closed loop, and the worst
case kept per start; and what a chunk takes to a worker (the closed loop as its settings)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from filters.assurance.engine import DisturbanceAt, FilteredLoop, ParamsAt, Simulation
from filters.assurance.falsify_plan import SearchPlan
from filters.assurance.search import CrossEntropySearch, RoundBest
from filters.assurance.simulator import make_closed_loop
from filters.model.value_function import ValueFunction

__all__ = ["LoopSpec", "SearchJob", "StartsChunk", "WorstFound", "search_chunk"]


@dataclass
class WorstFound:
    """The worst case found per start: of one chunk's starts, or (:meth:`joined`) of all N."""

    outcome: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray | None
    model_adversary_outcome: np.ndarray | None
    worst_is_model_adversary: np.ndarray
    worst_by_round: np.ndarray

    @classmethod
    def empty(cls, count: int, steps: int, plan: SearchPlan) -> WorstFound:
        k, p = plan.disturbance_dim, len(plan.beta_low)
        return cls(
            outcome=np.empty(count),
            disturbances=np.zeros((count, steps, k)) if k else None,
            betas=np.empty((count, steps, p)) if plan.vary_beta else None,
            model_adversary_outcome=np.full(count, np.nan) if plan.use_model else None,
            worst_is_model_adversary=np.zeros(count, dtype=bool),
            worst_by_round=np.empty((plan.settings.rounds, count)),
        )

    @classmethod
    def joined(cls, parts: list[WorstFound]) -> WorstFound:
        """The chunks' findings, in chunk order, as one (the starts of consecutive chunks)."""

        def join(name: str, axis: int = 0) -> np.ndarray | None:
            arrays = [getattr(part, name) for part in parts]
            return None if arrays[0] is None else np.concatenate(arrays, axis=axis)

        return cls(
            outcome=join("outcome"),
            disturbances=join("disturbances"),
            betas=join("betas"),
            model_adversary_outcome=join("model_adversary_outcome"),
            worst_is_model_adversary=join("worst_is_model_adversary"),
            worst_by_round=join("worst_by_round", axis=1),
        )


class StartsChunk(NamedTuple):
    """One chunk of starts: their indices (the keys of every random draw), states and β."""

    indices: np.ndarray
    states: np.ndarray
    params: np.ndarray


@dataclass(frozen=True)
class LoopSpec:
    """How to build the closed loop again on a worker: its arguments, the filter as its settings."""

    policy: Any
    filter_config: Any  # the filter's FilterConfig; None: no filter
    horizon_s: float
    dt: float
    steps: int
    countdown: bool
    certified_moves_only: bool

    @classmethod
    def of(cls, loop: FilteredLoop) -> LoopSpec:
        safety_filter = loop.safety_filter
        if safety_filter is not None and safety_filter.value_function.network is not loop.vf.network:
            raise ValueError("a SafetyFilter built on another model cannot travel to a worker: build it on vf")
        config = None if safety_filter is None else safety_filter.config
        return cls(loop.policy, config, loop.horizon_s, loop.dt, loop.steps, loop.countdown, loop.certified_moves_only)

    def build(self, vf: ValueFunction) -> FilteredLoop:
        filter_kwargs = None if self.filter_config is None else {"config": self.filter_config}
        return make_closed_loop(
            vf,
            self.policy,
            None if self.filter_config is None else "default",
            filter_kwargs,
            self.horizon_s,
            self.dt,
            self.steps,
            self.countdown,
            self.certified_moves_only,
        )


class SearchJob:
    """What every chunk of one search shares: the plan, and the closed loop. The driver's own loop
    is used where the chunk runs in the driver; it does not travel (pickling drops it), and a
    worker builds its own from :attr:`spec` with its copy of the model."""

    def __init__(self, plan: SearchPlan, loop: FilteredLoop, spec: LoopSpec | None):
        self.plan, self.loop, self.spec = plan, loop, spec

    def __getstate__(self) -> dict[str, Any]:
        if self.spec is None:  # made for the serial backend, whose loop is the driver's own
            raise TypeError("a search made for the serial backend does not travel to a worker")
        return {"plan": self.plan, "loop": None, "spec": self.spec}

    def loop_for(self, vf: ValueFunction) -> FilteredLoop:
        return self.loop if self.loop is not None else self.spec.build(vf)


def search_chunk(vf: ValueFunction, job: SearchJob, chunk: StartsChunk) -> WorstFound:
    """Every round of the search from one chunk of starts: what it found, per start of the chunk."""
    loop, plan = job.loop_for(vf), job.plan
    settings = plan.settings
    indices, chunk_states, chunk_params = chunk
    chunk_size, samples, k = len(indices), settings.samples, plan.disturbance_dim
    found = WorstFound.empty(chunk_size, loop.steps, plan)
    row_start = np.repeat(np.arange(chunk_size), samples)  # batch row → start within the chunk
    row_states, row_params = chunk_states[row_start], chunk_params[row_start]
    noise = loop.policy_noise(indices, settings.seed)
    model_rows = np.zeros(chunk_size * samples, dtype=bool)
    if plan.use_model:
        model_rows[::samples] = True
    search = CrossEntropySearch(
        settings, settings.generators(indices), lambda rngs: _first_candidates(plan, rngs, chunk_params), 0.0, 1.0
    )
    for round_index in range(settings.rounds):
        candidates = search.ask()  # round one: _first_candidates; then samples of the refitted Gaussians
        model_plays = plan.use_model and round_index == 0
        flat = candidates.reshape(chunk_size * samples, settings.segments, plan.dims)
        params_at, disturbance_at = _candidate_inputs(loop, plan, flat, row_params, model_rows if model_plays else None)
        simulated = loop.simulate(row_states, params_at, disturbance_at, noise, row_start, record_betas=plan.vary_beta)
        score = (plan.sign * simulated.outcome).reshape(chunk_size, samples)
        if model_plays:
            found.model_adversary_outcome[:] = simulated.outcome[model_rows]
            # d*'s realised play, averaged per segment: a seed for the Gaussian like any other row
            candidates[:, 0, :, :k] = _model_play_in_unit(
                plan, simulated.disturbances[model_rows], row_states[model_rows], row_params[model_rows]
            )
        _keep_improvements(found, plan, search.tell(candidates, score), simulated, model_plays)
    found.outcome[:] = plan.sign * search.best_score
    found.worst_by_round[:] = plan.sign * search.best_by_round
    return found


def _first_round(rng: np.random.Generator, samples: int, segments: int, dims: int, reserved: int) -> np.ndarray:
    """Round one's unit-coordinate sequences (samples, segments, dims): ``reserved`` placeholder rows
    (the model's d*), constant extreme sequences (at most half the rest), then random ones whose
    entries are uniform or, each with probability ½, at an extreme."""
    candidates = np.full((samples, segments, dims), 0.5)
    free = samples - reserved
    if free <= 0 or dims == 0:
        return candidates
    vertex_count = 2**dims
    extremes = min(vertex_count, free // 2)
    if extremes:
        chosen = np.arange(vertex_count) if extremes == vertex_count else rng.choice(vertex_count, extremes, False)
        bits = (chosen[:, None] >> np.arange(dims)) & 1
        candidates[reserved : reserved + extremes] = bits[:, None, :].astype(np.float64)
    rest = free - extremes
    uniform = rng.uniform(0.0, 1.0, (rest, segments, dims))
    snapped = rng.integers(0, 2, (rest, segments, dims)).astype(np.float64)
    candidates[reserved + extremes :] = np.where(rng.uniform(size=(rest, segments, dims)) < 0.5, snapped, uniform)
    return candidates


def _first_candidates(plan: SearchPlan, rngs: list[np.random.Generator], start_params: np.ndarray) -> np.ndarray:
    """Round one's candidates per start (starts, samples, segments, dims)."""
    samples, segments = plan.settings.samples, plan.settings.segments
    candidates = np.stack([_first_round(rng, samples, segments, plan.dims, plan.reserved) for rng in rngs])
    if plan.use_model and plan.vary_beta:  # d*'s rows keep the start's β throughout
        span = plan.param_span
        unit_params = (start_params - plan.beta_low) / np.where(span > 0, span, 1.0)
        candidates[:, 0, :, plan.disturbance_dim :] = unit_params[:, None]
    return candidates


def _candidate_inputs(
    loop: FilteredLoop,
    plan: SearchPlan,
    flat: np.ndarray,
    start_params: np.ndarray,
    model_rows: np.ndarray | None,
) -> tuple[ParamsAt, DisturbanceAt]:
    """β and disturbance per step for candidate sequences ``flat`` (B, segments, dims) in unit
    coordinates; ``model_rows`` (a mask) play the model's d* instead."""
    k, step_segment = plan.disturbance_dim, plan.step_segment
    low, span = plan.beta_low, plan.param_span

    def params_at(step: int) -> np.ndarray:
        segment = step_segment[step]
        if not plan.vary_beta or segment == 0:  # the first segment keeps the certified start's β
            return start_params
        return low + flat[:, segment, k:] * span

    def disturbance_at(step: int, x: np.ndarray, beta: np.ndarray) -> np.ndarray | None:
        if plan.disturbance_map is None:
            return None
        disturbance = plan.disturbance_map.to_set(flat[:, step_segment[step], :k], x, beta)
        if model_rows is not None:
            disturbance[model_rows] = loop.model_disturbance(step, x[model_rows], beta[model_rows])
        return disturbance

    return params_at, disturbance_at


def _model_play_in_unit(
    plan: SearchPlan, applied: np.ndarray, start_states: np.ndarray, start_params: np.ndarray
) -> np.ndarray:
    """The d* rows' applied disturbances (starts, steps, k) in unit coordinates (read at the start
    state and β), averaged per segment: (starts, segments, k)."""
    count, steps = applied.shape[:2]
    seen = np.broadcast_to(start_states[:, None], (count, steps, start_states.shape[1]))
    unit = plan.disturbance_map.to_unit(applied, seen, start_params[:, None])
    step_segment = plan.step_segment[:-1]
    segments = range(plan.settings.segments)
    return np.stack([unit[:, step_segment == segment].mean(axis=1) for segment in segments], axis=1)


def _keep_improvements(
    found: WorstFound, plan: SearchPlan, best: RoundBest, simulated: Simulation, model_plays: bool
) -> None:
    """Record the rollouts of each start's best candidate of this round (into ``found``, one entry
    per start of the chunk) where it beats the earlier rounds' best."""
    improved_starts = np.flatnonzero(best.improved)
    best_rows = improved_starts * plan.settings.samples + best.index[best.improved]  # their batch rows
    if found.disturbances is not None:
        found.disturbances[improved_starts] = simulated.disturbances[best_rows]
    if found.betas is not None:
        found.betas[improved_starts] = simulated.betas[best_rows]
    found.worst_is_model_adversary[improved_starts] = (best.index[best.improved] == 0) if model_plays else False
