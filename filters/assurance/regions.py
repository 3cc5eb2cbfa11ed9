"""Named input regions a certificate can cover: the model's whole box, or the starts an env draws.

A model-adversary certificate over the whole box says little about where users start when one δ
must cover the regions where the model is optimistic. A certificate over a named region draws its
calibration and fresh samples from that region instead, so its level holds for the states users
start in. The region is stored with the certificate (:meth:`InputRegion.record`), so that a user
reads what is certified where.

- :func:`box_region`: the model's trained box (the whole-box certificate's region);
- :func:`env_start_region`: the (state, β) pairs a scenario's env draws at reset, read through its
  native vector env (``safety_states`` and ``betas``), or its single env where it has no vector
  env, for any registered scenario with an env, a plugin's included.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from filters.model.value_function import ValueFunction

__all__ = [
    "REGION_NAMES",
    "InputRegion",
    "box_region",
    "env_start_region",
    "env_starts_of_seeds",
    "named_region",
    "start_seeds",
]

#: the regions :func:`named_region` builds by name
REGION_NAMES = ("box", "env_starts")

#: starts drawn per vector env reset: one batch of envs at a time keeps the memory flat
_STARTS_PER_RESET = 4096

#: draw(count, rng) → (states (count, n), params (count, p))
Draw = Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class InputRegion:
    """A set of (state, β) that a certificate covers, named and described, with its sampler."""

    name: str
    description: str
    draw: Draw
    #: the env settings an env-start region was drawn with (None: a region of no env)
    env_kwargs: dict[str, Any] | None = None

    def sample(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``count`` samples (states, params) of the region, drawn with ``rng``."""
        if count < 0:
            raise ValueError(f"a region sample needs a count of at least 0, got {count}")
        states, params = self.draw(count, rng)
        if len(states) != count or len(params) != count:
            raise RuntimeError(f"region {self.name!r} drew {len(states)} states and {len(params)} params, not {count}")
        return np.asarray(states, dtype=np.float64), np.asarray(params, dtype=np.float64)

    def record(self) -> dict[str, str]:
        """What the model's JSON stores of the region beside its certificate (an env-start region's
        env settings too, so that a reader can tell which env's starts it covers)."""
        record: dict[str, Any] = {"name": self.name, "description": self.description}
        if self.env_kwargs is not None:
            record["env_kwargs"] = dict(self.env_kwargs)
        return record


def start_seeds(count: int, rng: np.random.Generator) -> list[int]:
    """The reset seeds of ``count`` env starts, drawn from ``rng``: start i is the single env's
    ``reset(seed=start_seeds(...)[i])``."""
    return [int(seed) for seed in rng.integers(0, 2**31 - 1, size=count)]


def box_region(vf: ValueFunction) -> InputRegion:
    """The model's trained box, uniform in states and β."""
    system = vf.system

    def draw(count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
        params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
        return states, params

    return InputRegion("box", "the model's trained box of states and parameters, uniform", draw)


def env_start_region(scenario: str, vf: ValueFunction, env_kwargs: dict[str, Any] | None = None) -> InputRegion:
    """The starts the scenario's env draws at reset (its default settings, or ``env_kwargs``): the
    model's state (``safety_states``) and β (``betas``) of each sub-env of its native vector env
    (of its single env, reset once a start, where it has none), reset with one seed per start drawn
    from the sampler's generator (:func:`start_seeds`)."""
    from safe_envs.scenarios import get_scenario

    spec = get_scenario(scenario)
    overrides = dict(env_kwargs or {})

    def draw(count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        if spec.vector_entry_point is None:
            return env_starts_of_seeds(scenario, vf, start_seeds(count, rng), overrides)
        # the seeds of one vector env's reset at a time, drawn as each batch is reset
        batches = [min(_STARTS_PER_RESET, count - start) for start in range(0, count, _STARTS_PER_RESET)]
        drawn = [env_starts_of_seeds(scenario, vf, start_seeds(size, rng), overrides) for size in batches]
        if not drawn:
            return np.empty((0, vf.system.state_dim)), np.empty((0, vf.system.beta_dim))
        return np.concatenate([states for states, _ in drawn]), np.concatenate([params for _, params in drawn])

    settings = ", ".join(f"{key}={value!r}" for key, value in sorted(overrides.items()))
    description = f"the starts {spec.env_id} draws at reset" + (f" ({settings})" if settings else "")
    return InputRegion("env_starts", description, draw, overrides)


def env_starts_of_seeds(
    scenario: str, vf: ValueFunction, seeds: list[int], env_kwargs: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The model state and β of the scenario's env reset with each seed (its vector env, a batch
    of sub-envs at a time, or its single env where it has none): (states (k, n), params (k, p))."""
    from safe_envs.scenarios import get_scenario

    spec, overrides = get_scenario(scenario), dict(env_kwargs or {})
    if spec.vector_entry_point is None:  # a scenario with a single env only (e.g. a plugin's)
        return _single_env_starts(spec, vf, overrides, seeds)
    states, params = [], []
    for start in range(0, len(seeds), _STARTS_PER_RESET):
        batch = seeds[start : start + _STARTS_PER_RESET]
        envs = spec.make_vector_env(len(batch), vf, **overrides)
        try:
            envs.reset(seed=batch)
            states.append(np.array(envs.safety_states(), dtype=np.float64))
            params.append(np.array(envs.betas, dtype=np.float64).reshape(len(batch), -1))
        finally:
            envs.close()
    if not states:
        return np.empty((0, vf.system.state_dim)), np.empty((0, vf.system.beta_dim))
    return np.concatenate(states), np.concatenate(params)


def _single_env_starts(spec: Any, vf: ValueFunction, overrides: dict[str, Any], seeds: list[int]):
    """(states, params) of the single env reset with each seed: one reset a start, as a vector env
    resets its sub-envs."""
    env = spec.make_env(vf, **overrides)
    try:
        starts = []
        for seed in seeds:
            env.reset(seed=seed)
            core = env.unwrapped
            starts.append(
                (np.array(core.safety_state(), dtype=np.float64), np.atleast_1d(core.beta).astype(np.float64))
            )
    finally:
        env.close()
    if not starts:
        return np.empty((0, vf.system.state_dim)), np.empty((0, vf.system.beta_dim))
    return np.stack([state for state, _ in starts]), np.stack([beta for _, beta in starts])


def named_region(name: str, vf: ValueFunction, scenario: str | None = None) -> InputRegion:
    """The region called ``name`` (one of :data:`REGION_NAMES`) for the model (and its scenario)."""
    if name == "box":
        return box_region(vf)
    if name == "env_starts":
        scenario = scenario or vf.scenario
        if scenario is None:
            raise ValueError("the region 'env_starts' needs the model's scenario, and this model names none")
        return env_start_region(scenario, vf)
    raise ValueError(f"unknown region {name!r}: choose one of {', '.join(REGION_NAMES)}")
