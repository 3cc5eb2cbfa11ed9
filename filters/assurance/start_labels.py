"""Which episode starts a certificate covers: the box certificate, or the one over the env's starts.

The evaluation calls a start *safe* where the labelling filter's convention puts it on the safe
side of its threshold, the box certificate's level (:mod:`filters.guard.convention`). One δ over
the whole box is set by the regions where the model is optimistic, so it may call few of the
starts users fly safe. Where the model also holds a certificate over the env's own starts
(``region_certifications.env_starts``, :mod:`filters.assurance.regions`) and that region is the
evaluation's start distribution, a start below that certificate's level is certified as well:
:func:`region_certified_starts` says which, for any scenario with an env (a plugin's included).

The region covers an evaluation's starts where it was drawn with the same env settings, or where
the evaluation's settings draw the same starts as the region's on a probe of seeds (a β schedule
or an episode length that leaves the resets alone).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from filters.assurance.regions import env_starts_of_seeds, start_seeds
from filters.guard.convention import CONVENTION_QUERY, safety_convention
from filters.model.value_function import ValueFunction

__all__ = ["covering_start_certificate", "region_certified_starts"]

#: seeds reset under both settings to tell whether two env settings draw the same starts
PROBE_STARTS = 32


def covering_start_certificate(
    vf: ValueFunction, scenario: str, env_kwargs: dict[str, Any] | None = None
) -> dict[str, Any] | None:
    """The model's certificate over the env's starts where it covers the starts the scenario's env
    draws with ``env_kwargs`` (the evaluation's overrides), else None."""
    from safe_envs.scenarios import get_scenario

    record = (vf.metadata.get("region_certifications") or {}).get("env_starts")
    if not record or "level" not in record:
        return None
    region = record.get("region") or {}
    if not str(region.get("description", "")).startswith(f"the starts {get_scenario(scenario).env_id} "):
        return None
    stored, wanted = dict(region.get("env_kwargs") or {}), dict(env_kwargs or {})
    if stored == wanted:
        return record
    seeds = start_seeds(PROBE_STARTS, np.random.default_rng(0))
    theirs = env_starts_of_seeds(scenario, vf, seeds, stored)
    ours = env_starts_of_seeds(scenario, vf, seeds, wanted)
    same = all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(theirs, ours, strict=True))
    return record if same else None


def region_certified_starts(
    vf: ValueFunction, scenario: str, seeds: list[int], env_kwargs: dict[str, Any] | None = None
) -> np.ndarray | None:
    """Whether the start of each episode seed lies below the level of the model's certificate over
    the env's starts (bool (k,)), by the labelling convention with that level in place of the box
    one; None where the model holds no such certificate covering these starts, or where it
    certifies a verdict the env does not use (a reach model whose tube the env keeps out of), or
    where the env asks for V at another time-to-go than the model's horizon the certificate is at."""
    from safe_envs.scenarios import get_scenario

    record = covering_start_certificate(vf, scenario, env_kwargs)
    if record is None:
        return None
    env = get_scenario(scenario).make_env(vf, **dict(env_kwargs or {}))
    try:
        env.reset(seed=int(seeds[0]) if len(seeds) else None)
        core = env.unwrapped
        convention = safety_convention(vf, core)
        horizon = convention.horizon(core)
        reaction = float(getattr(core, "reaction_margin", 0.0))
    finally:
        env.close()
    if (vf.problem == "avoid") != convention.tube_is_unsafe:
        return None
    if horizon is not None and abs(float(horizon) - vf.horizon) > 1e-9:
        return None  # the certificate speaks of V at the model's horizon, not at a shorter deadline
    states, params = env_starts_of_seeds(scenario, vf, [int(seed) for seed in seeds], env_kwargs)
    values = vf.with_options(**CONVENTION_QUERY).value(states, params, horizon=horizon)
    threshold = convention.sign * float(record["level"]) + reaction
    return convention.margins(values) > threshold
