"""Search-based falsification of a filtered closed loop: adversarial disturbances and β schedules.

A certificate (:mod:`filters.assurance.certificates`) bounds how often the model's own optimal
play contradicts its verdict; it says nothing about a filtered loop driven by a policy that
knows nothing of safety against an adversary that is *not* the model's d*. The falsifier
searches for such adversaries: from states the model accepts, it simulates the filtered closed
loop on the engine (:mod:`filters.assurance.engine`: the native vector env under the vector safety
filter, the adversary's inputs through its channel) batched over (starts × candidate sequences), and looks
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
- The policy (see :mod:`filters.assurance.engine`) draws its random actions once per start
  and step, so candidates of one start face the same policy and the search optimises a
  deterministic function.

Memory stays bounded: starts are processed in chunks of at most ``chunk_rows`` rollouts. The
chunks run on a backend (:mod:`filters.assurance.backend`): in this process, or as Ray tasks.
Every random draw is keyed by the start's index, so a chunk gives the same bits wherever it runs,
and the results are put back in chunk order.

This module is the entry point and puts the chunks' findings together; the plan of a search (its
fixed settings, the chunk size) is :mod:`filters.assurance.falsify_plan`, and the search from one
chunk of starts (its rounds, the candidates' inputs, what travels to a worker) is
:mod:`filters.assurance.falsify_chunk`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Literal

import numpy as np

from filters.assurance.arguments import LoopInputs, check_loop_inputs, positive_integer
from filters.assurance.backend import Backend, using_backend
from filters.assurance.engine import FilteredLoop
from filters.assurance.falsification_result import FalsificationResult
from filters.assurance.falsify_chunk import LoopSpec, SearchJob, StartsChunk, WorstFound, search_chunk
from filters.assurance.falsify_plan import (
    RECORD_LIMIT,
    SearchPlan,
    check_search_settings,
    plan_search,
    starts_per_chunk,
)
from filters.assurance.search import SearchSettings, search_settings
from filters.assurance.simulator import PolicyFn, RolloutResult, make_closed_loop, optimal_policy, rollout
from filters.guard.convention import rollout_contradicts
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.deprecation import renamed_keywords
from safe_envs.systems.base import ControlAffineSystem

__all__ = [
    "CHUNK_ROWS",
    "RECORD_LIMIT",
    "FalsificationResult",
    "RolloutResult",
    "SearchSettings",
    "falsify",
    "optimal_policy",
    "rollout",
]

#: the most rollouts a chunk of starts holds by default (one batch; one task on a backend)
CHUNK_ROWS = 4096


@renamed_keywords(vf="value_function", params="beta", filter="safety_filter")
def falsify(
    value_function: ValueFunction,
    starts: Any,
    beta: Any,
    settings: SearchSettings | None = None,
    *,
    horizon_s: float,
    dt: float,
    policy: Literal["random", "zero"] | PolicyFn = "random",
    safety_filter: SafetyFilter | Literal["default"] | None = "default",  # None: the loop runs unfiltered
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
    settings = search_settings(settings, search, "falsify", stacklevel=4)  # under renamed_keywords
    inputs = check_loop_inputs(value_function, starts, beta, horizon_s, dt)
    if method not in ("cem", "random"):
        raise ValueError(f"method must be 'cem' or 'random', got {method!r}")
    chunk_rows = positive_integer("chunk_rows", chunk_rows)
    check_search_settings(value_function.system, inputs.steps, settings.segments, vary_beta, certified_moves_only)
    loop = make_closed_loop(
        value_function,
        policy,
        safety_filter,
        filter_kwargs,
        inputs.horizon_s,
        inputs.dt,
        inputs.steps,
        countdown,
        bool(certified_moves_only),
    )
    rounds = settings.rounds if method == "cem" else 1
    plan = plan_search(
        value_function.system, dataclasses.replace(settings, rounds=rounds), inputs.steps, vary_beta, model_adversary
    )
    found = _search_all(
        value_function, loop, plan, inputs.states, inputs.params, chunk_rows, backend, address, progress
    )
    return _result(value_function.system, loop, plan, inputs, found, method, begin)


def _result(
    system: ControlAffineSystem,
    loop: FilteredLoop,
    plan: SearchPlan,
    inputs: LoopInputs,
    found: WorstFound,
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


def _search_all(
    vf: ValueFunction,
    loop: FilteredLoop,
    plan: SearchPlan,
    states: np.ndarray,
    params: np.ndarray,
    chunk_rows: int,
    backend: str | Backend | None,
    address: str | None,
    progress: bool,
) -> WorstFound:
    """The search from every start, in chunks on the backend, put back in start order."""
    count = len(states)
    per_chunk = starts_per_chunk(vf.system, plan, loop.steps, chunk_rows)
    chunks = [
        StartsChunk(indices, states[indices], params[indices])
        for indices in (np.arange(first, min(count, first + per_chunk)) for first in range(0, count, per_chunk))
    ]
    with using_backend(backend, address) as runner:
        job = SearchJob(plan, loop, None if runner.name == "serial" else LoopSpec.of(loop))
        parts = runner.map(
            search_chunk,
            vf,
            job,
            chunks,
            sizes=[len(chunk.indices) for chunk in chunks],
            desc="falsifier" if progress else None,
            unit="start",
        )
    return WorstFound.joined(parts)
