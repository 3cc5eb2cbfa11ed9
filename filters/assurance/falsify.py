"""Search-based falsification of a filtered closed loop: adversarial disturbances and β schedules.

A certificate (:mod:`filters.assurance.certificates`) bounds how often the model's own optimal
play contradicts its verdict; it says nothing about a filtered loop driven by a policy that
knows nothing of safety against an adversary that is *not* the model's d*. The falsifier
searches for such adversaries: from states the model accepts, it simulates the filtered closed
loop (:mod:`filters.assurance.simulator`) batched over (starts × candidate sequences), and looks
for the disturbance sequences (and, with ``vary_beta``, the β schedules within the parameter
bounds) that bring it closest to failure.

- A candidate is piecewise constant over ``segments`` equal pieces of the horizon; its values
  live in unit coordinates z ∈ [0, 1]^k mapped onto the input set at the current (x, β)
  (:class:`filters.assurance.input_sets.UnitMap`). With ``vary_beta`` the first segment keeps
  the start's β (the start is the one the model certified) and the others pick β anywhere in
  the trained box.
- The outcome of a rollout is the closed-loop outcome of :mod:`filters.assurance.outcome`
  (the lowest l, with the constraint carried along). The attacker minimises ``sign · outcome``
  (sign +1 avoid, −1 reach).
- The search's settings are a :class:`~filters.assurance.search.SearchSettings` (``samples``,
  ``rounds``, ``segments``, ``elite_fraction``, ``seed``, …), and the search is its
  :class:`~filters.assurance.search.CrossEntropySearch` over unit coordinates.
  ``method="random"``: one round of ``samples`` sequences per start (random shooting).
  ``method="cem"``: ``rounds`` rounds; after each, a diagonal Gaussian per start over the
  piecewise-constant values (clipped to the set) is refitted to the elite fraction of the lowest
  outcomes (this round's and the elites kept from before). Its first round is random shooting's
  round with the same seed, so CEM's worst case is never worse for the attacker than random
  shooting's with the same ``samples`` and ``seed``.
- The first round includes, per start, the model's own adversary d*(∇V) as a feedback (where the
  system has a disturbance), constant extreme sequences, and random ones whose values are
  uniform or at the box's extremes (bang-bang play is often the worst for affine dynamics).
- The policy (see :mod:`filters.assurance.simulator`) draws its random actions once per start
  and step, so candidates of one start face the same policy and the search optimises a
  deterministic function.

Memory stays bounded: starts are processed in chunks of at most ``chunk_rows`` rollouts. The
chunks run on a backend (:mod:`filters.assurance.backend`): in this process, or as Ray tasks.
Every random draw is keyed by the start's index, so a chunk gives the same bits wherever it runs,
and the results are put back in chunk order.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

from filters.assurance.arguments import LoopInputs, check_loop_inputs, positive_integer
from filters.assurance.backend import Backend, using_backend
from filters.assurance.falsification_result import FalsificationResult
from filters.assurance.input_sets import UnitMap
from filters.assurance.search import CrossEntropySearch, RoundBest, SearchSettings, search_settings
from filters.assurance.simulator import (
    ClosedLoop,
    DisturbanceAt,
    ParamsAt,
    PolicyFn,
    RolloutResult,
    Simulation,
    make_closed_loop,
    optimal_policy,
    rollout,
    segment_of_step,
)
from filters.guard.convention import rollout_contradicts
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.systems.base import ControlAffineSystem

__all__ = [
    "CHUNK_ROWS",
    "FalsificationResult",
    "RolloutResult",
    "SearchSettings",
    "falsify",
    "optimal_policy",
    "rollout",
]

#: the most rollouts a chunk of starts holds by default (one batch; one task on a backend)
CHUNK_ROWS = 4096
#: the most float64 numbers the per-step records of one chunk hold (64 MB): chunks shrink for long horizons
RECORD_LIMIT = 8_000_000


@dataclass(frozen=True)
class _SearchPlan:
    """The fixed settings of one search, derived from :func:`falsify`'s arguments."""

    #: +1 for avoid problems, −1 for reach: the attacker minimises sign · outcome
    sign: float
    #: unit coordinates of the disturbance set; None for a system without disturbance
    disturbance_map: UnitMap | None
    vary_beta: bool
    #: the search's settings (one round for random shooting)
    settings: SearchSettings
    #: whether each start's first candidate of round one plays the model's d*
    use_model: bool
    #: step → segment index (steps + 1,)
    step_segment: np.ndarray
    param_low: np.ndarray
    param_span: np.ndarray

    @property
    def disturbance_dim(self) -> int:
        return 0 if self.disturbance_map is None else self.disturbance_map.dim

    @property
    def dims(self) -> int:
        """Unit coordinates per segment: the disturbance's, then β's where it varies."""
        return self.disturbance_dim + (len(self.param_low) if self.vary_beta else 0)

    @property
    def reserved(self) -> int:
        """Round one's rows per start kept for the model's d*."""
        return 1 if self.use_model else 0


@dataclass
class _WorstFound:
    """The worst case found per start: of one chunk's starts, or (:meth:`joined`) of all N."""

    outcome: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray | None
    model_adversary_outcome: np.ndarray | None
    worst_is_model_adversary: np.ndarray
    worst_by_round: np.ndarray

    @classmethod
    def empty(cls, count: int, steps: int, plan: _SearchPlan) -> _WorstFound:
        k, p = plan.disturbance_dim, len(plan.param_low)
        return cls(
            outcome=np.empty(count),
            disturbances=np.zeros((count, steps, k)) if k else None,
            betas=np.empty((count, steps, p)) if plan.vary_beta else None,
            model_adversary_outcome=np.full(count, np.nan) if plan.use_model else None,
            worst_is_model_adversary=np.zeros(count, dtype=bool),
            worst_by_round=np.empty((plan.settings.rounds, count)),
        )

    @classmethod
    def joined(cls, parts: list[_WorstFound]) -> _WorstFound:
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


class _StartsChunk(NamedTuple):
    """One chunk of starts: their indices (the keys of every random draw), states and β."""

    indices: np.ndarray
    states: np.ndarray
    params: np.ndarray


@dataclass(frozen=True)
class _LoopSpec:
    """How to build the closed loop again on a worker: its arguments, the filter as its settings."""

    policy: Any
    filter_config: Any  # the filter's FilterConfig; None: no filter
    horizon_s: float
    dt: float
    steps: int
    countdown: bool
    certified_moves_only: bool

    @classmethod
    def of(cls, loop: ClosedLoop) -> _LoopSpec:
        safety_filter = loop.safety_filter
        if safety_filter is not None and safety_filter.value_function.network is not loop.vf.network:
            raise ValueError("a SafetyFilter built on another model cannot travel to a worker: build it on vf")
        config = None if safety_filter is None else safety_filter.config
        return cls(loop.policy, config, loop.horizon_s, loop.dt, loop.steps, loop.countdown, loop.certified_moves_only)

    def build(self, vf: ValueFunction) -> ClosedLoop:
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


class _SearchJob:
    """What every chunk of one search shares: the plan, and the closed loop. The driver's own loop
    is used where the chunk runs in the driver; it does not travel (pickling drops it), and a
    worker builds its own from :attr:`spec` with its copy of the model."""

    def __init__(self, plan: _SearchPlan, loop: ClosedLoop, spec: _LoopSpec | None):
        self.plan, self.loop, self.spec = plan, loop, spec

    def __getstate__(self) -> dict[str, Any]:
        if self.spec is None:  # made for the serial backend, whose loop is the driver's own
            raise TypeError("a search made for the serial backend does not travel to a worker")
        return {"plan": self.plan, "loop": None, "spec": self.spec}

    def loop_for(self, vf: ValueFunction) -> ClosedLoop:
        return self.loop if self.loop is not None else self.spec.build(vf)


def falsify(
    vf: ValueFunction,
    starts: Any,
    params: Any,
    settings: SearchSettings | None = None,
    *,
    horizon_s: float,
    dt: float,
    policy: Literal["random", "zero"] | PolicyFn = "random",
    filter: SafetyFilter | Literal["default"] | None = "default",  # noqa: A002  (None: the loop runs unfiltered)
    filter_kwargs: dict[str, Any] | None = None,
    method: Literal["cem", "random"] = "cem",
    vary_beta: bool = False,
    certified_moves_only: bool = False,
    model_adversary: bool = True,
    countdown: bool | None = None,
    chunk_rows: int = CHUNK_ROWS,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
    **search: Any,
) -> FalsificationResult:
    """Search for disturbance sequences (and β schedules, with ``vary_beta``) that drive the filtered
    closed loop from ``starts`` (N, n) at ``params`` (N, p) or (p,) into failure; see the module docstring.

    ``settings``: the search's :class:`~filters.assurance.search.SearchSettings` (default: its
    defaults, 16 samples × 3 rounds over 8 segments); its fields may also be passed one by one
    (``samples=8, rounds=2, seed=5``: they replace those of ``settings``), and ``iterations`` is the
    deprecated name of ``rounds``. ``method="random"`` runs one round (random shooting).

    ``filter``: ``"default"`` (a :class:`SafetyFilter` built with ``filter_kwargs``), a built one, or
    None (no filter). ``model_adversary``: include the model's d* feedback as one first-round
    candidate per start. ``countdown``: the filter queries V at the time left of ``horizon_s``
    (None: yes for reach problems, as the rocket env does; else at the model's horizon, receding).
    ``certified_moves_only`` (with ``vary_beta``): a β change that would leave the state outside the
    certified set at the new β is refused (β stays), so the search attacks the filter, not the
    certificate's fixed β.

    ``backend``: ``"serial"`` (default), ``"ray"`` (with ``address``, see
    :mod:`filters.assurance.backend`) or a backend object; the chunks of ``chunk_rows`` rollouts
    are the same on each, and so is the result. ``progress``: a bar over the starts.
    """
    begin = time.perf_counter()
    settings = search_settings(settings, search, "falsify")
    inputs = check_loop_inputs(vf, starts, params, horizon_s, dt)
    if method not in ("cem", "random"):
        raise ValueError(f"method must be 'cem' or 'random', got {method!r}")
    chunk_rows = positive_integer("chunk_rows", chunk_rows)
    _check_search_settings(vf.system, inputs.steps, settings.segments, vary_beta, certified_moves_only)
    loop = make_closed_loop(
        vf,
        policy,
        filter,
        filter_kwargs,
        inputs.horizon_s,
        inputs.dt,
        inputs.steps,
        countdown,
        bool(certified_moves_only),
    )
    rounds = settings.rounds if method == "cem" else 1
    plan = _plan(vf.system, dataclasses.replace(settings, rounds=rounds), inputs.steps, vary_beta, model_adversary)
    found = _search_all(vf, loop, plan, inputs.states, inputs.params, chunk_rows, backend, address, progress)
    return _result(vf.system, loop, plan, inputs, found, method, begin)


def _result(
    system: ControlAffineSystem,
    loop: ClosedLoop,
    plan: _SearchPlan,
    inputs: LoopInputs,
    found: _WorstFound,
    method: str,
    begin: float,
) -> FalsificationResult:
    """What the search found from ``inputs``' starts, with the loop's view of them."""
    margins, threshold = loop.start_margins(inputs.states, inputs.params)
    return FalsificationResult(
        scenario=system.name,
        problem=system.problem,
        method=method,
        filtered=loop.safety_filter is not None,
        starts=inputs.states,
        params=inputs.params,
        start_margin=margins,
        threshold=threshold,
        outcome=found.outcome,
        failed=rollout_contradicts(plan.sign, found.outcome),
        disturbances=found.disturbances,
        betas=found.betas,
        worst_is_model_adversary=found.worst_is_model_adversary,
        model_adversary_outcome=found.model_adversary_outcome,
        worst_by_round=found.worst_by_round,
        rollouts=len(inputs.states) * plan.settings.samples * plan.settings.rounds,
        horizon_s=inputs.horizon_s,
        dt=inputs.dt,
        segments=plan.settings.segments,
        seconds=round(time.perf_counter() - begin, 2),
    )


def _plan(
    system: ControlAffineSystem, settings: SearchSettings, steps: int, vary_beta: bool, model_adversary: bool
) -> _SearchPlan:
    """The fixed settings of one search of ``system`` over ``steps`` steps."""
    return _SearchPlan(
        sign=1.0 if system.problem == "avoid" else -1.0,
        disturbance_map=UnitMap(system.disturbance_set, "disturbance") if system.has_disturbance else None,
        vary_beta=vary_beta,
        settings=settings,
        use_model=bool(model_adversary) and system.has_disturbance,
        step_segment=segment_of_step(settings.segments, steps),
        param_low=system.param_low,
        param_span=system.param_high - system.param_low,
    )


def _search_all(
    vf: ValueFunction,
    loop: ClosedLoop,
    plan: _SearchPlan,
    states: np.ndarray,
    params: np.ndarray,
    chunk_rows: int,
    backend: str | Backend | None,
    address: str | None,
    progress: bool,
) -> _WorstFound:
    """The search from every start, in chunks on the backend, put back in start order."""
    count = len(states)
    per_chunk = _starts_per_chunk(vf.system, plan, loop.steps, chunk_rows)
    chunks = [
        _StartsChunk(indices, states[indices], params[indices])
        for indices in (np.arange(first, min(count, first + per_chunk)) for first in range(0, count, per_chunk))
    ]
    with using_backend(backend, address) as runner:
        job = _SearchJob(plan, loop, None if runner.name == "serial" else _LoopSpec.of(loop))
        parts = runner.map(
            _search_chunk,
            vf,
            job,
            chunks,
            sizes=[len(chunk.indices) for chunk in chunks],
            desc="falsifier" if progress else None,
            unit="start",
        )
    return _WorstFound.joined(parts)


def _check_search_settings(
    system: ControlAffineSystem,
    steps: int,
    segments: int,
    vary_beta: bool,
    certified_moves_only: bool,
) -> None:
    if segments > steps:
        raise ValueError(f"segments ({segments}) must not exceed the number of steps ({steps})")
    if certified_moves_only and not vary_beta:
        raise ValueError("certified_moves_only restricts β schedules: it needs vary_beta=True")
    if not system.has_disturbance and not vary_beta:
        raise ValueError(f"{system.name} has no disturbance: the adversary needs vary_beta=True (a β schedule)")


def _starts_per_chunk(system: ControlAffineSystem, plan: _SearchPlan, steps: int, chunk_rows: int) -> int:
    """Starts per chunk: at most ``chunk_rows`` rollouts, and few enough that the per-step records stay
    within RECORD_LIMIT."""
    recorded = steps * (plan.dims + system.state_dim + system.control_dim)
    return max(1, min(chunk_rows, RECORD_LIMIT // max(1, recorded)) // plan.settings.samples)


def _search_chunk(vf: ValueFunction, job: _SearchJob, chunk: _StartsChunk) -> _WorstFound:
    """Every round of the search from one chunk of starts: what it found, per start of the chunk."""
    loop, plan = job.loop_for(vf), job.plan
    settings = plan.settings
    indices, chunk_states, chunk_params = chunk
    chunk_size, samples, k = len(indices), settings.samples, plan.disturbance_dim
    found = _WorstFound.empty(chunk_size, loop.steps, plan)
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


def _first_candidates(plan: _SearchPlan, rngs: list[np.random.Generator], start_params: np.ndarray) -> np.ndarray:
    """Round one's candidates per start (starts, samples, segments, dims)."""
    samples, segments = plan.settings.samples, plan.settings.segments
    candidates = np.stack([_first_round(rng, samples, segments, plan.dims, plan.reserved) for rng in rngs])
    if plan.use_model and plan.vary_beta:  # d*'s rows keep the start's β throughout
        span = plan.param_span
        unit_params = (start_params - plan.param_low) / np.where(span > 0, span, 1.0)
        candidates[:, 0, :, plan.disturbance_dim :] = unit_params[:, None]
    return candidates


def _candidate_inputs(
    loop: ClosedLoop,
    plan: _SearchPlan,
    flat: np.ndarray,
    start_params: np.ndarray,
    model_rows: np.ndarray | None,
) -> tuple[ParamsAt, DisturbanceAt]:
    """β and disturbance per step for candidate sequences ``flat`` (B, segments, dims) in unit
    coordinates; ``model_rows`` (a mask) play the model's d* instead."""
    k, step_segment = plan.disturbance_dim, plan.step_segment
    low, span = plan.param_low, plan.param_span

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
    plan: _SearchPlan, applied: np.ndarray, start_states: np.ndarray, start_params: np.ndarray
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
    found: _WorstFound, plan: _SearchPlan, best: RoundBest, simulated: Simulation, model_plays: bool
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
