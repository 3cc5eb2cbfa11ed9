"""The batched rollout engine: many episodes of one scenario in lockstep under one filter mode.

Each step's filter decision for the whole batch is one network query, and so is the move of
every worst-case opponent (``safe_envs.opponents.plan_opponents``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from filters.assurance.statistics import EpisodeResult
from filters.guard.convention import safety_convention
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.opponents import plan_opponents
from safe_envs.scenarios import ScenarioSpec

MODES = ("none", "nominal", "adaptive")
Policy = Callable[[list[Any], np.ndarray], np.ndarray]


class RandomPolicy:
    """Uniformly random actions in each env's action space (a policy that knows nothing of safety).

    Called directly it draws from one generator, seeded by ``seed``. An evaluation asks it for the
    policy of each chunk of episodes (:meth:`for_chunk`), whose generator is keyed by ``seed`` and
    the chunk's first episode seed: the draws then do not depend on where or in which order the
    chunks run (:mod:`filters.assurance.backend`).
    """

    def __init__(self, seed: int = 0, chunk_key: int | None = None):
        self.seed = seed
        self._rng = np.random.default_rng(seed if chunk_key is None else [seed, chunk_key])

    def __call__(self, cores: list[Any], observations: np.ndarray) -> np.ndarray:
        space = cores[0].action_space
        return self._rng.uniform(space.low, space.high, (len(cores), *space.shape)).astype(np.float32)

    def for_chunk(self, seeds: list[int]) -> RandomPolicy:
        """The policy of the chunk of episodes ``seeds``: its own generator, keyed by the first seed."""
        return RandomPolicy(self.seed, int(seeds[0]))


def random_policy(seed: int = 0) -> RandomPolicy:
    """Uniformly random actions in each env's action space (see :class:`RandomPolicy`)."""
    return RandomPolicy(seed)


def entered_tube_by_beta_change(old_margins: np.ndarray, new_margins: np.ndarray) -> np.ndarray:
    """Whether a β change put each state inside the new tube (margin ≤ 0 at the new β) while it was
    outside the old one (margin > 0 at the previous β). No filter can save that: the episode is no
    longer *recoverable*."""
    return (np.asarray(new_margins) <= 0) & (np.asarray(old_margins) > 0)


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
) -> list[EpisodeResult]:
    """Run one batch of episodes in lockstep under ``mode`` (``policy``: the scenario's task policy by default).

    ``started_safe`` marks the episodes whose start the model calls safe at the true β (the
    convention of :mod:`filters.guard.convention`, the same for every mode). ``recoverable`` is False
    once a β change puts the state inside the new tube while it was outside the old one, after the
    same step (:func:`entered_tube_by_beta_change`): no filter can save that.
    """
    if mode not in MODES:
        raise ValueError(f"unknown filter mode {mode!r}; expected one of {MODES}")
    policy = policy or spec.task_policy
    envs = [spec.make_env(vf, **(env_overrides or {})) for _ in seeds]
    cores = [env.unwrapped for env in envs]
    safety = SafetyFilter(vf, mode="adaptive" if mode == "none" else mode, threshold=threshold, **(filter_kwargs or {}))
    safety.check_env(cores[0])
    convention = safety_convention(vf, cores[0], threshold)
    results = [EpisodeResult(seed, mode) for seed in seeds]
    options = reset_options if reset_options is not None else [None] * len(seeds)
    resets = [env.reset(seed=seed, options=o) for env, seed, o in zip(envs, seeds, options, strict=True)]
    observations = [obs for obs, _ in resets]
    _, margins = convention.query(vf, cores)
    for result, margin, (_, info) in zip(results, margins, resets, strict=True):
        result.started_safe = bool(convention.is_safe(margin))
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
            result.failure |= bool(info.get(spec.failure_key, False))
            result.success |= bool(info.get(spec.success_key, False))
            result.min_clearance = min(result.min_clearance, info.get("clearance", math.inf))
            if not (terminated or truncated):
                still.append(i)
        after = np.stack([np.asarray(core.beta, dtype=np.float64) for core in live])
        changed = np.flatnonzero(np.any(after != before, axis=1))
        if changed.size:
            moved = [live[j] for j in changed]
            _, new_margin = convention.query(vf, moved)
            _, old_margin = convention.query(vf, moved, before[changed])
            for j in changed[entered_tube_by_beta_change(old_margin, new_margin)]:
                results[active[j]].recoverable = False
        active = still
    for env in envs:
        env.close()
    return results
