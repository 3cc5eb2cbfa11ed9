"""Uniform samples of a model's trained domain, and of the set the model accepts at a level."""

from __future__ import annotations

import numpy as np

from filters.assurance.regions import InputRegion
from filters.model.value_function import ValueFunction

__all__ = ["MAX_REJECTION_DRAWS", "sample_accepted", "sample_domain"]

#: rejection sampling gives up (with an error) once it has drawn this many states at an acceptance
#: rate that would need more than twice as many
MAX_REJECTION_DRAWS = 20_000_000


def sample_domain(vf: ValueFunction, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform states and parameters in the model's trained domain."""
    system = vf.system
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    return states, params


def sample_accepted(
    vf: ValueFunction,
    count: int,
    level: float,
    rng: np.random.Generator,
    as_filtered: bool = False,
    region: InputRegion | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Uniform samples (states, params) of the set the model accepts at ``level``: sign · V > level,
    sign +1 for avoid and −1 for reach (rejection sampling).

    ``as_filtered``: judge each sample as a filter reads it, V at ``system.canonical_state(x)``. For
    a system with a symmetry (three vehicles) that representative can differ from the sample
    itself (a car beyond the box is projected onto it), and the network is only nearly invariant,
    so a closed loop must start from states its filter calls safe.

    ``region``: draw from this region (:mod:`filters.assurance.regions`) instead of the whole box.
    """
    sign = vf.tube_sign
    query = vf.with_options(outside_states="extrapolate")
    kept_states, kept_params, total, drawn = [], [], 0, 0
    # a region's draws can cost an env reset each: smaller batches there
    batch = max(4 * count, 10_000 if region is None else 1_000)
    where = "box" if region is None else f"region {region.name!r}"
    while total < count:
        if drawn >= MAX_REJECTION_DRAWS and total < count * drawn / MAX_REJECTION_DRAWS / 2:
            raise RuntimeError(
                f"the set the model accepts at level {sign * level:+.4f} is {total / drawn:.2e} of the {where}: "
                f"{count:,} samples of it would take ~{count * drawn / max(total, 1):,.0f} draws. The level sits "
                "beyond almost all of the model's values (a violation deep inside the model's set raised it there)"
            )
        states, params = sample_domain(vf, batch, rng) if region is None else region.sample(batch, rng)
        judged = vf.system.canonical_state(states) if as_filtered else states
        keep = sign * query.value(judged, params) > level
        kept_states.append(states[keep])
        kept_params.append(params[keep])
        total += int(keep.sum())
        drawn += batch
    return np.concatenate(kept_states)[:count], np.concatenate(kept_params)[:count]
