"""The batched rollout engine: many episodes of one scenario in lockstep under one filter mode.

Two engines run a batch, with the same episodes for the same seeds:

- ``"vector"`` (the default where the scenario has a native vector env): one
  ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` env, one row per episode, under
  :class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper` (nominal, adaptive) or bare
  ("none"). A step is array operations for the whole batch: the policy (the task policies'
  batched forms, :mod:`safe_envs.vector.task_policies`), one filter decision, one worst-case
  opponent query, the dynamics; the results are read from the info arrays.
- ``"single"``: one single env per episode, stepped one by one in Python, with the filter's
  decision and every worst-case opponent's move still one query for the batch
  (``safe_envs.opponents.plan_opponents``). It runs scenarios without a vector env (a user's
  plugin) and policies that need the env cores themselves (``needs_cores = True``).

**Policies.** A :data:`Policy` is ``(cores, observations) → actions`` for the episodes still
running, cores being the single envs' ``unwrapped`` cores. On the vector engine a policy that has
a ``vector_actions(vector_env, rows, observations)`` method (:class:`RandomPolicy`) is called with
the rows of the running episodes, a scenario's task policy runs in its batched form, and any other
policy is given read-only views of the rows with the cores' attribute names
(:mod:`safe_envs.vector.rows`).

**How finished episodes are kept.** The vector env runs with NEXT_STEP autoreset: a row whose
episode ended is reset by the next step and runs on, ignored, until every row of the batch has
ended (its result was taken on the step its episode ended). Gymnasium's DISABLED mode would refuse
every further step of the batch once one row has ended. The policy is asked only for the running
rows (a random policy draws as many actions as the single engine does); the ignored rows hold the
action 0 (clipped into the action box).

**What is counted.** Besides the scenario's failure and success flags, an episode records whether
the agent left the workspace (``info["out_of_bounds"]``, where the env reports it: an outcome of
its own) and on how many steps the filter had no option it could call safe
(``info["no_safe_action"]``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from filters.assurance.engine import filtered_stepper
from filters.assurance.statistics import EpisodeResult
from filters.guard.convention import CONVENTION_QUERY, entered_tube_by_beta_change
from filters.guard.safety_filter import SafetyFilter
from filters.guard.vector_wrapper import VectorEnvRows
from filters.model.value_function import ValueFunction
from safe_envs.opponents import plan_opponents
from safe_envs.scenarios import ScenarioSpec
from safe_envs.vector.rows import row_views
from safe_envs.vector.task_policies import BatchedTaskPolicy, batched_task_policy

MODES = ("none", "nominal", "adaptive")
ENGINES = ("vector", "single")
#: the info key of an env that ends an episode where the agent leaves its workspace
OUT_OF_BOUNDS_KEY = "out_of_bounds"
Policy = Callable[[list[Any], np.ndarray], np.ndarray]


class RandomPolicy:
    """Uniformly random actions in each env's action space (a policy that knows nothing of safety).

    Called directly it draws from one generator, seeded by ``seed``. An evaluation asks it for the
    policy of each chunk of episodes (:meth:`for_chunk`), whose generator is keyed by ``seed`` and
    the chunk's first episode seed: the draws then do not depend on where or in which order the
    chunks run (:mod:`filters.assurance.backend`). Both engines draw one action per running
    episode per step, in episode order, so they draw the same actions.
    """

    def __init__(self, seed: int = 0, chunk_key: int | None = None):
        self.seed = seed
        self._rng = np.random.default_rng(seed if chunk_key is None else [seed, chunk_key])

    def __call__(self, cores: list[Any], observations: np.ndarray) -> np.ndarray:
        return self._draw(cores[0].action_space, len(cores))

    def vector_actions(self, env: Any, rows: np.ndarray, observations: np.ndarray) -> np.ndarray:
        """The actions of the vector env's running rows ``rows``: what :meth:`__call__` draws for as many cores."""
        return self._draw(env.single_action_space, len(rows))

    def _draw(self, space: Any, count: int) -> np.ndarray:
        return self._rng.uniform(space.low, space.high, (count, *space.shape)).astype(np.float32)

    def for_chunk(self, seeds: list[int]) -> RandomPolicy:
        """The policy of the chunk of episodes ``seeds``: its own generator, keyed by the first seed."""
        return RandomPolicy(self.seed, int(seeds[0]))


def random_policy(seed: int = 0) -> RandomPolicy:
    """Uniformly random actions in each env's action space (see :class:`RandomPolicy`)."""
    return RandomPolicy(seed)


def choose_engine(spec: ScenarioSpec, policy: Policy | None = None, engine: str | None = None) -> str:
    """The engine that runs ``spec``'s batches: ``engine``, checked, or by default ``"vector"`` where
    the scenario has a native vector env and the policy does not declare ``needs_cores``."""
    needs_cores = bool(getattr(policy, "needs_cores", False))
    if engine is None:
        return "vector" if spec.vector_entry_point is not None and not needs_cores else "single"
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {ENGINES} (or None: the default)")
    if engine == "vector" and spec.vector_entry_point is None:
        raise ValueError(
            f"scenario {spec.name!r} has no native vector env (ScenarioSpec.vector_entry_point): use engine='single'"
        )
    if engine == "vector" and needs_cores:
        raise ValueError("the policy declares needs_cores = True: it runs on engine='single', with the env cores")
    return engine


def run_batch(
    spec: ScenarioSpec,
    vf: ValueFunction,
    mode: str,
    seeds: list[int],
    threshold: float | None,
    policy: Policy | None = None,
    env_overrides: dict[str, Any] | None = None,
    filter_kwargs: dict[str, Any] | None = None,
    reset_options: list[dict[str, Any] | None] | None = None,
    *,
    engine: str | None = None,
) -> list[EpisodeResult]:
    """Run one batch of episodes in lockstep under ``mode`` (``policy``: the scenario's task policy by default).

    ``started_safe`` marks the episodes whose start the model calls safe at the true β (the
    convention of :mod:`filters.guard.convention`, the same for every mode). ``recoverable`` is False
    once a β change puts the state inside the new tube while it was outside the old one, after the
    same step (:func:`filters.guard.convention.entered_tube_by_beta_change`): no filter can save
    that. ``engine``: ``"vector"`` or ``"single"`` (the module docstring; None: :func:`choose_engine`'s
    default); both give the same episodes.
    """
    if mode not in MODES:
        raise ValueError(f"unknown filter mode {mode!r}; expected one of {MODES}")
    if reset_options is not None and len(reset_options) != len(seeds):
        raise ValueError(f"reset_options must have one entry per seed ({len(seeds)}), got {len(reset_options)}")
    run = _run_vector if choose_engine(spec, policy, engine) == "vector" else _run_single
    return run(spec, vf, mode, list(seeds), threshold, policy, env_overrides, filter_kwargs, reset_options)


# ----- the single-env engine --------------------------------------------------------------------
def _run_single(spec, vf, mode, seeds, threshold, policy, env_overrides, filter_kwargs, reset_options):
    policy = policy or spec.task_policy
    envs = [spec.make_env(vf, **(env_overrides or {})) for _ in seeds]
    cores = [env.unwrapped for env in envs]
    safety = SafetyFilter(vf, mode="adaptive" if mode == "none" else mode, threshold=threshold, **(filter_kwargs or {}))
    safety.check_env(cores[0])
    verdict = start_verdict(vf, cores[0], threshold, filter_kwargs)
    convention = verdict.convention  # the labelling filter's, settled for this env by check_env
    results = [EpisodeResult(seed, mode) for seed in seeds]
    options = reset_options if reset_options is not None else [None] * len(seeds)
    resets = [env.reset(seed=seed, options=o) for env, seed, o in zip(envs, seeds, options, strict=True)]
    observations = [obs for obs, _ in resets]
    _, margins = convention.query(vf, cores)
    safe_starts = convention.is_safe(margins)
    if verdict.method == "trajectory":
        idle = np.zeros((len(cores), *cores[0].action_space.shape), dtype=np.float32)
        safe_starts = ~verdict.filter(cores, idle)[1]["no_safe_action"]
    for result, safe, (_, info) in zip(results, safe_starts, resets, strict=True):
        result.started_safe = bool(safe)
        result.min_clearance = info.get("clearance", math.inf)
    active = list(range(len(envs)))
    while active:
        live = [cores[i] for i in active]
        actions = policy(live, np.stack([observations[i] for i in active]))
        if mode != "none":
            actions, details = safety.filter(live, actions)
        plan_opponents(live)
        before = np.stack([np.asarray(core.beta, dtype=np.float64) for core in live])
        still = []
        for j, i in enumerate(active):
            observations[i], reward, terminated, truncated, info = envs[i].step(actions[j])
            result = results[i]
            result.steps += 1
            result.return_ += reward
            result.filtered_steps += int(mode != "none" and details["filter_active"][j])
            result.no_safe_steps += int(mode != "none" and details["no_safe_action"][j])
            result.out_of_bounds |= bool(info.get(OUT_OF_BOUNDS_KEY, False))
            result.failure |= bool(info.get(spec.failure_key, False))
            result.success |= bool(info.get(spec.success_key, False))
            result.min_clearance = min(result.min_clearance, info.get("clearance", math.inf))
            if not (terminated or truncated):
                still.append(i)
        after = np.stack([np.asarray(core.beta, dtype=np.float64) for core in live])
        changed = np.flatnonzero(np.any(after != before, axis=1))
        if changed.size:
            moved = [live[j] for j in changed]
            _, new_margin = convention.query(vf, moved, verdict.planning_beta(after[changed]))
            _, old_margin = convention.query(vf, moved, verdict.planning_beta(before[changed]), predicted=True)
            for j in changed[entered_tube_by_beta_change(old_margin, new_margin)]:
                results[active[j]].recoverable = False
        active = still
    for env in envs:
        env.close()
    return results


# ----- the vector engine ------------------------------------------------------------------------
#: (vector env, running rows (M,), their observations (M, …)) → their actions (M, a)
RowPolicy = Callable[[Any, np.ndarray, np.ndarray], np.ndarray]


def rows_policy(policy: Policy | None, spec: ScenarioSpec) -> RowPolicy:
    """``policy`` (None: the scenario's task policy) as the vector engine calls it, on running rows."""
    policy = policy or spec.task_policy
    vector_actions = getattr(policy, "vector_actions", None)
    if callable(vector_actions):
        return vector_actions
    batched: BatchedTaskPolicy | None = batched_task_policy(policy)
    if batched is not None:
        return batched
    return lambda env, rows, observations: policy(row_views(env, rows), observations)


class _Outcomes:
    """The per-episode results of a vector batch, as arrays (one entry per row)."""

    def __init__(self, count: int):
        self.failure = np.zeros(count, dtype=bool)
        self.success = np.zeros(count, dtype=bool)
        self.steps = np.zeros(count, dtype=np.int64)
        self.filtered_steps = np.zeros(count, dtype=np.int64)
        self.no_safe_steps = np.zeros(count, dtype=np.int64)
        self.out_of_bounds = np.zeros(count, dtype=bool)
        self.min_clearance = np.full(count, math.inf)
        self.returns = np.zeros(count)
        self.started_safe = np.ones(count, dtype=bool)
        self.recoverable = np.ones(count, dtype=bool)

    def results(self, seeds: list[int], mode: str) -> list[EpisodeResult]:
        return [
            EpisodeResult(
                seed,
                mode,
                failure=bool(self.failure[i]),
                success=bool(self.success[i]),
                steps=int(self.steps[i]),
                filtered_steps=int(self.filtered_steps[i]),
                min_clearance=float(self.min_clearance[i]),
                return_=float(self.returns[i]),
                started_safe=bool(self.started_safe[i]),
                recoverable=bool(self.recoverable[i]),
                out_of_bounds=bool(self.out_of_bounds[i]),
                no_safe_steps=int(self.no_safe_steps[i]),
            )
            for i, seed in enumerate(seeds)
        ]


def _run_vector(spec, vf, mode, seeds, threshold, policy, env_overrides, filter_kwargs, reset_options):
    count = len(seeds)
    act = rows_policy(policy, spec)
    envs = spec.make_vector_env(count, vf, autoreset_mode=AutoresetMode.NEXT_STEP, **(env_overrides or {}))
    try:
        filter_mode = "adaptive" if mode == "none" else mode
        safety = SafetyFilter(vf, mode=filter_mode, threshold=threshold, **(filter_kwargs or {}))
        if mode == "none":
            safety.check_env(envs.single_env)  # the same warnings about the model as a filtered run
        stepper = filtered_stepper(envs, None if mode == "none" else safety)
        verdict = start_verdict(vf, envs.single_env, threshold, filter_kwargs)
        convention = verdict.convention  # the labelling filter's, settled for this env by check_env
        query = vf.with_options(**CONVENTION_QUERY)
        outcomes = _Outcomes(count)
        observations, clearance = _reset(stepper, seeds, reset_options)
        outcomes.min_clearance = clearance
        everyone = np.arange(count)
        outcomes.started_safe = convention.is_safe(convention.vector_margins(query, envs, everyone, envs.beta))
        if verdict.method == "trajectory":
            idle = np.zeros((count, *envs.single_action_space.shape), dtype=np.float32)
            states, params = envs.safety_states(everyone), envs.beta.copy()
            details = verdict.decide(states, params, idle, envs.safety_horizon, VectorEnvRows(envs))[1]
            outcomes.started_safe = ~details["no_safe_action"]
        space = envs.single_action_space
        idle = np.clip(np.zeros(space.shape), space.low, space.high)
        running = np.ones(count, dtype=bool)
        while running.any():
            rows = np.flatnonzero(running)
            chosen = np.asarray(act(envs, rows, observations[rows]))
            if chosen.size != len(rows) * math.prod(space.shape):
                raise ValueError(
                    f"the policy must return actions of shape ({len(rows)}, {space.shape}), got {chosen.shape}"
                )
            actions = np.empty((count, *space.shape), dtype=np.result_type(chosen.dtype, np.float32))
            actions[:] = idle
            actions[rows] = chosen.reshape(len(rows), *space.shape)
            before = envs.beta[rows].copy()
            observations, rewards, terminated, truncated, infos = stepper.step(actions)
            _record(outcomes, spec, mode, rows, rewards, infos)
            entered = convention.rows_entering_tube(query, envs, rows, before, verdict.planning_beta)
            outcomes.recoverable[entered] = False
            running[rows] = ~(terminated[rows] | truncated[rows])
    finally:
        envs.close()
    return outcomes.results(seeds, mode)


def start_verdict(vf: ValueFunction, core: Any, threshold: float | None, filter_kwargs: dict | None) -> SafetyFilter:
    """The adaptive filter whose judgement labels the episodes, the same for every mode.

    Where it checks the agent's own paths (the trajectory method), a start is *safe* if its first
    decision finds a clear path at the β it plans against (the human's lowest reachable belief):
    ``no_safe_action`` False. Elsewhere the convention's margin at the state decides. Its
    :meth:`~SafetyFilter.planning_beta` also labels the β changes that end recoverability.
    """
    verdict = SafetyFilter(vf, mode="adaptive", threshold=threshold, **(filter_kwargs or {}))
    verdict.check_env(core)
    return verdict


def _reset(stepper: Any, seeds: list[int], reset_options: list[dict[str, Any] | None] | None):
    """Reset every row with its seed (and its own options, where given): (observations, clearances)."""
    count = len(seeds)
    observations, infos = stepper.reset(seed=list(seeds))
    clearance = _column(infos, "clearance", math.inf, np.arange(count)).astype(np.float64)
    for row, options in enumerate(reset_options or []):
        if options is None:
            continue
        mask = np.zeros(count, dtype=bool)
        mask[row] = True
        row_seeds: list[int | None] = [None] * count
        row_seeds[row] = seeds[row]  # a fresh generator: the start of a single env reset with this seed
        observations, infos = stepper.reset(seed=row_seeds, options={**options, "reset_mask": mask})
        clearance[row] = _column(infos, "clearance", math.inf, np.array([row]))[0]
    return observations, clearance


def _column(infos: dict[str, Any], key: str, default: Any, rows: np.ndarray) -> np.ndarray:
    """``info[key]`` of the sub-envs ``rows`` (``default`` where the key or its mask is absent)."""
    values = infos.get(key)
    if values is None:
        return np.full(len(rows), default)
    mask = infos.get(f"_{key}")
    picked = np.asarray(values)[rows]
    return picked if mask is None else np.where(mask[rows], picked, default)


def _record(outcomes: _Outcomes, spec: ScenarioSpec, mode: str, rows: np.ndarray, rewards, infos) -> None:
    """Fold one step of the running rows into their results."""
    outcomes.steps[rows] += 1
    outcomes.returns[rows] += rewards[rows]
    if mode != "none":
        outcomes.filtered_steps[rows] += _column(infos, "filter_active", False, rows).astype(np.int64)
        outcomes.no_safe_steps[rows] += _column(infos, "no_safe_action", False, rows).astype(np.int64)
    outcomes.out_of_bounds[rows] |= _column(infos, OUT_OF_BOUNDS_KEY, False, rows).astype(bool)
    outcomes.failure[rows] |= _column(infos, spec.failure_key, False, rows).astype(bool)
    outcomes.success[rows] |= _column(infos, spec.success_key, False, rows).astype(bool)
    clearance = _column(infos, "clearance", math.inf, rows).astype(np.float64)
    outcomes.min_clearance[rows] = np.minimum(outcomes.min_clearance[rows], clearance)
