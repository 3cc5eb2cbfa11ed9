"""The scenario registry: everything the library knows about a scenario, declared in one place.

A scenario is a system description plus a Gymnasium environment that simulates it. Each
scenario declares one :class:`ScenarioSpec` next to its own code (the bottom of its env file)
and registers it with :func:`register_scenario`; Gymnasium's registration, the trainer's
defaults, the evaluation's task policy and failure/success keys, the CLIs' choices, the demos
and the parametrised tests all read it from here. A user registers a scenario of their own the
same way, from outside the package::

    register_scenario(ScenarioSpec(name="dubins_disc", system=DubinsDisc, env_id="DubinsDisc-v0",
                                   entry_point=DubinsDiscEnv, task_policy=drive_to_goal,
                                   failure_key="collision", success_key="goal_reached"))

This module depends on the system base class only: the simulator side never imports the learner.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.systems.base import ControlAffineSystem

#: A batched task policy: (env cores, observations (N, …)) → actions (N, a) in the env's units.
TaskPolicy = Callable[[list[Any], np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario: its system, its env, its task, and how the tools treat it.

    - ``system``: a callable returning the system description (usually its class).
    - ``env_id`` / ``entry_point``: the Gymnasium id and the env class (or ``"module:Class"``).
    - ``task_policy``: what the filter protects in evaluations and demos, batched over env cores.
    - ``failure_key`` / ``success_key``: boolean ``info`` entries that mark a failed or a
      successful episode.
    - ``worst_case_opponent``: the env's default opponent plays the value function's worst-case
      disturbance, so the tools pass the env a ``value_function``.
    - ``eval_env_kwargs``: the env settings of the rollout evaluation and RL training.
    - ``train_defaults``: :class:`filters.training.TrainConfig` fields of the default recipe.
    - ``demo``: ``"module:function"`` (or a callable) of the scenario's demo, called as
      ``demo(value_function, out_path, **options)``; ``demo_figure`` its default output.
    - ``vector_entry_point``: the native vector env (a ``gymnasium.vector.VectorEnv`` taking
      ``num_envs`` and the single env's keyword arguments), or None; with one,
      ``gym.make_vec(env_id, num_envs=N)`` builds it, and "sync"/"async" still build N single envs.
    - ``env_versions``: the env's other Gymnasium ids (later versions), each with the keyword
      arguments it registers as its defaults: the same classes, other defaults
      (:meth:`version_overrides` turns one into the evaluation's env overrides).
    """

    name: str
    system: Callable[[], ControlAffineSystem]
    env_id: str
    entry_point: Any
    task_policy: TaskPolicy
    failure_key: str = "collision"
    success_key: str = "goal_reached"
    worst_case_opponent: bool = False
    eval_env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    train_defaults: Mapping[str, Any] = field(default_factory=dict)
    demo: str | Callable[..., Any] | None = None
    demo_figure: str | None = None
    description: str = ""
    vector_entry_point: Any = None
    env_versions: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"scenario name must be a Python identifier, got {self.name!r}")
        if not callable(self.system):
            raise TypeError(f"scenario {self.name!r}: system must be a class or factory, got {self.system!r}")
        if not callable(self.task_policy):
            raise TypeError(f"scenario {self.name!r}: task_policy must be callable, got {self.task_policy!r}")
        object.__setattr__(self, "eval_env_kwargs", MappingProxyType(dict(self.eval_env_kwargs)))
        object.__setattr__(self, "train_defaults", MappingProxyType(dict(self.train_defaults)))
        versions = {env_id: MappingProxyType(dict(kwargs)) for env_id, kwargs in self.env_versions.items()}
        if self.env_id in versions:
            raise ValueError(f"scenario {self.name!r}: env_versions repeats its env_id {self.env_id!r}")
        object.__setattr__(self, "env_versions", MappingProxyType(versions))

    @property
    def env_ids(self) -> tuple[str, ...]:
        """Every Gymnasium id of the scenario's env: ``env_id`` first, then ``env_versions``."""
        return (self.env_id, *self.env_versions)

    def version_id(self, version: str) -> str:
        """The scenario's env id of ``version`` (e.g. ``"v1"``); a ValueError names the known ones."""
        for env_id in self.env_ids:
            if env_id.rpartition("-")[2] == version:
                return env_id
        raise ValueError(f"scenario {self.name!r} has no env version {version!r}; its ids are {self.env_ids}")

    def version_overrides(self, env_id: str) -> dict[str, Any]:
        """Env overrides under which :meth:`make_env` builds ``env_id``'s episodes: its registered
        defaults (none for ``env_id`` itself), which replace the evaluation's settings they name."""
        if env_id == self.env_id:
            return {}
        if env_id not in self.env_versions:
            raise ValueError(f"scenario {self.name!r} has no env id {env_id!r}; its ids are {self.env_ids}")
        return dict(self.env_versions[env_id])

    def make_system(self) -> ControlAffineSystem:
        """A fresh system description; its ``name`` must be the scenario's."""
        system = self.system()
        if not isinstance(system, ControlAffineSystem):
            raise TypeError(f"scenario {self.name!r}: system() gave {type(system).__name__}, not a ControlAffineSystem")
        if system.name != self.name:
            raise ValueError(f"scenario {self.name!r}: its system is named {system.name!r}")
        return system

    def env_kwargs(self, value_function: Any = None, **overrides: Any) -> dict[str, Any]:
        """The evaluation's env kwargs, with the value function where the opponent needs it."""
        kwargs = {**self.eval_env_kwargs, **overrides}
        if self.worst_case_opponent and value_function is not None:
            kwargs.setdefault("value_function", value_function)
        return kwargs

    def make_env(self, value_function: Any = None, **overrides: Any) -> gym.Env:
        """``gym.make`` of the scenario's env with the evaluation's settings."""
        with older_version_chosen():
            return gym.make(self.env_id, **self.env_kwargs(value_function, **overrides))

    def make_vector_env(self, num_envs: int, value_function: Any = None, **overrides: Any) -> gym.vector.VectorEnv:
        """``gym.make_vec`` of the scenario's native vector env with the evaluation's settings."""
        if self.vector_entry_point is None:
            raise ValueError(f"scenario {self.name!r} has no native vector env (vector_entry_point)")
        kwargs = self.env_kwargs(value_function, **overrides)
        with older_version_chosen():
            return gym.make_vec(self.env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)

    def load_demo(self) -> Callable[..., Any]:
        """The demo function, imported on first use (the demos live with the learner)."""
        if self.demo is None:
            raise ValueError(f"scenario {self.name!r} has no demo")
        if callable(self.demo):
            return self.demo
        module_name, _, attribute = self.demo.partition(":")
        import importlib

        return getattr(importlib.import_module(module_name), attribute)


@contextlib.contextmanager
def older_version_chosen() -> Iterator[None]:
    """Silence Gymnasium's "out of date" warning: the scenario's ``env_id`` is the version its tools
    run (``-v0`` stays for reproducibility; ``env_versions`` holds the later ones)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*is out of date\. You should consider upgrading")
        yield


_REGISTRY: dict[str, ScenarioSpec] = {}


def register_scenario(spec: ScenarioSpec, *, replace: bool = False) -> ScenarioSpec:
    """Add a scenario (and its Gymnasium id) to the registry; returns the spec.

    Re-registering a name is an error unless ``replace=True`` (e.g. a user's variant).
    """
    if not isinstance(spec, ScenarioSpec):
        raise TypeError(f"register_scenario expects a ScenarioSpec, got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"scenario {spec.name!r} is already registered; pass replace=True to replace it")
    spec.make_system()  # fail now, not at the first query, if the system does not fit
    _REGISTRY[spec.name] = spec
    for env_id in spec.env_ids:
        if replace or env_id not in gym.registry:
            kwargs = dict(spec.env_versions.get(env_id, {}))
            gym.register(
                id=env_id, entry_point=spec.entry_point, vector_entry_point=spec.vector_entry_point, kwargs=kwargs
            )
    return spec


def unregister_scenario(name: str) -> None:
    """Remove a scenario, and its Gymnasium ids unless another registered scenario shares them (a
    user's variant of a shipped scenario runs the shipped env: removing the variant keeps it)."""
    spec = get_scenario(name)
    del _REGISTRY[name]
    for env_id in spec.env_ids:
        if all(env_id not in other.env_ids for other in _REGISTRY.values()):
            gym.registry.pop(env_id, None)


def get_scenario(name: str) -> ScenarioSpec:
    """The registered spec of a scenario; a ValueError names the known ones otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; expected one of {scenario_names()}") from None


def scenario_names() -> list[str]:
    """The registered scenario names, sorted (the CLIs' choices)."""
    return sorted(_REGISTRY)


def is_scenario(name: Any) -> bool:
    """Whether ``name`` is a registered scenario name."""
    return isinstance(name, str) and name in _REGISTRY


def get_system(name: str) -> ControlAffineSystem:
    """A fresh description of a registered scenario's system."""
    return get_scenario(name).make_system()
