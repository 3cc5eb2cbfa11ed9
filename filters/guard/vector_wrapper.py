"""The safety filter around a vector env: one batched decision for all N sub-envs per step.

:class:`SafetyFilterVectorWrapper` is the vector form of
:class:`~filters.guard.safety_filter.SafetyFilterWrapper`, and decides through the same
:meth:`SafetyFilter.decide <filters.guard.safety_filter.SafetyFilter.decide>`: V for every sub-env
in one query, then ∇V and the method's candidates (look-ahead successors, trajectory paths) in one
query for the rows close to the threshold. It wraps

- a native vector env (:class:`safe_envs.vector.ParamVectorEnv`, ``gym.make_vec(...,
  vectorization_mode="vector_entry_point")``): states, β, time-to-go and motion states are read
  from its arrays (:class:`VectorEnvRows`);
- a ``gymnasium.vector.SyncVectorEnv`` of single envs: each sub-env's ``unwrapped`` core is read,
  as :meth:`SafetyFilter.filter` reads a list of cores.

**Wrappers below the filter** follow the single wrapper's rule (:mod:`filters.guard.action_chain`):
the filter judges the action the core applies. Between the filter and the vector env, vector
wrappers that leave actions alone pass (observation and reward wrappers, episode statistics,
rendering, and any class with ``preserves_actions = True``); the vector ``RescaleAction`` and
``ClipAction`` are followed with their own single-env maps, applied to the whole batch; every
other wrapper that transforms actions or overrides ``step`` is refused by name, as is
``DictInfoToList`` (the filter adds its keys to a dict of arrays). In a ``SyncVectorEnv`` each
sub-env's own wrapper stack is read with :func:`~filters.guard.action_chain.action_chain`.

**Autoreset.** Under ``NEXT_STEP`` a sub-env whose episode ended on the previous step is reset by
this step and ignores its action: its row is decided with the others (one query) but reports
``filter_active`` and ``no_safe_action`` False, and its ``value``, ``margin`` and action keys are masked out; its
``beta_used`` is the new episode's, as a single wrapper's reset reports it. Under ``SAME_STEP``
every sub-env applies its action, and the filter's keys describe that step's decision for every
row (they are not moved into ``final_info``).

``info`` gains, as arrays with ``_key`` masks: ``filter_active``, ``no_safe_action``, ``value``, ``margin``,
``beta_used``, ``invalid_action``, ``outside_domain``, ``policy_action``, ``filtered_action`` and
``applied_action``, each meaning what the single wrapper's key means for its sub-env.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium.vector import (
    AutoresetMode,
    SyncVectorEnv,
    VectorActionWrapper,
    VectorEnv,
    VectorObservationWrapper,
    VectorRewardWrapper,
    VectorWrapper,
)
from gymnasium.wrappers import vector as vector_wrappers

from filters.guard.action_chain import ActionChain, action_chain
from filters.guard.config import FilterConfig
from filters.guard.safety_filter import CoreRows, FilterSettingsView, SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.vector import ParamVectorEnv

__all__ = ["SafetyFilterVectorWrapper", "VectorEnvRows", "vector_action_chain"]

# vector wrappers that override ``step`` without touching the actions or how long they are held
_ACTION_PRESERVING = (
    VectorObservationWrapper,
    VectorRewardWrapper,
    vector_wrappers.RecordEpisodeStatistics,
    vector_wrappers.NormalizeReward,
    vector_wrappers.RecordVideo,
    vector_wrappers.HumanRendering,
)
_FOLLOWED = (vector_wrappers.RescaleAction, vector_wrappers.ClipAction)


def vector_action_chain(env: VectorEnv) -> tuple[ActionChain, VectorEnv]:
    """The action maps of the vector wrappers from ``env`` down to its vector env, and that vector env;
    a ValueError names a wrapper the filter cannot follow."""
    layers = []
    while isinstance(env, VectorWrapper):
        layers.extend(_vector_layers(env))
        env = env.env
    return ActionChain(tuple(layers)), env


def _vector_layers(wrapper: VectorWrapper) -> tuple:
    """The maps of one vector wrapper (none where it leaves actions alone)."""
    cls, name = type(wrapper), type(wrapper).__name__
    if getattr(cls, "preserves_actions", False) is True:
        return ()
    if isinstance(wrapper, _FOLLOWED):  # its single-env wrapper's maps, on the whole batch
        return action_chain(wrapper.wrapper).layers
    place_above = f"Place it above the filter: {name}(SafetyFilterVectorWrapper(envs, value_function), ...)"
    if isinstance(wrapper, VectorActionWrapper):
        raise ValueError(
            f"{name} sits between the safety filter and the vector env and transforms actions, so the filter "
            f"would judge another action than the sub-envs apply. {place_above}"
        )
    if isinstance(wrapper, vector_wrappers.DictInfoToList):
        raise ValueError(
            f"{name} sits between the safety filter and the vector env: the filter adds its keys to a dict of "
            f"arrays, not to a list of dicts. {place_above}"
        )
    if isinstance(wrapper, _ACTION_PRESERVING) or cls.step is VectorWrapper.step:
        return ()
    raise ValueError(
        f"{name} sits between the safety filter and the vector env and overrides step(), so it may change the "
        f"actions or how long they are held. {place_above}, or, if it passes every action on unchanged for one "
        f"step, set preserves_actions = True on {name}"
    )


class VectorEnvRows:
    """:class:`~filters.guard.safety_filter.EnvRows` for a native vector env: its arrays, by row."""

    __slots__ = ("env", "action_space", "action_is_control")

    def __init__(self, env: ParamVectorEnv):
        self.env = env
        self.action_space = env.single_action_space
        self.action_is_control = env.action_is_control

    def motion_states(self, rows: np.ndarray) -> np.ndarray:
        return self.env.motion_states(rows)

    def actions_from_gradients(self, rows: np.ndarray, gradients: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The env's safe actions for ``rows``; the env computes them for all its sub-envs at once,
        so the other rows get a zero ∇V, whose actions are dropped."""
        env = self.env
        if len(rows) == env.num_envs:
            return env.actions_from_gradients(gradients, params)
        every_gradient = np.zeros((env.num_envs, gradients.shape[1]))
        every_gradient[rows] = gradients
        every_param = np.repeat(params[:1], env.num_envs, axis=0)
        every_param[rows] = params
        return env.actions_from_gradients(every_gradient, every_param)[rows]


class SafetyFilterVectorWrapper(FilterSettingsView, VectorWrapper):
    """Gymnasium vector wrapper: the safety filter for every sub-env, decided in one batched query.

    ``SafetyFilterVectorWrapper(envs, value_function, mode="adaptive", ...)``: the settings are a
    :class:`FilterConfig` (``config``) and/or its fields as keywords, as for the single wrapper; or
    ``value_function`` is a built :class:`SafetyFilter`, which then decides (and takes no settings).
    See the module docstring for the vector envs it wraps, the wrappers it follows and the ``info`` keys.
    """

    def __init__(
        self,
        env: VectorEnv,
        value_function: ValueFunction | SafetyFilter,
        config: FilterConfig | None = None,
        **options: Any,
    ):
        if not isinstance(env, VectorEnv):
            raise TypeError(
                f"SafetyFilterVectorWrapper wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}; "
                "wrap a single env in SafetyFilterWrapper"
            )
        super().__init__(env)
        if isinstance(value_function, SafetyFilter) and (config is not None or options):
            raise ValueError("pass a built SafetyFilter or a value function with its settings, not both")
        built = isinstance(value_function, SafetyFilter)
        self.safety_filter = value_function if built else SafetyFilter(value_function, config, **options)
        self.action_chain, base = vector_action_chain(env)
        self.base_env = base
        #: each sub-env's own wrapper stack (a SyncVectorEnv's), None where none transforms actions
        self.sub_env_chains: tuple[ActionChain, ...] | None = None
        if isinstance(base, ParamVectorEnv):
            self._cores = None
            self._rows = VectorEnvRows(base)
            self.safety_filter.check_env(base.single_env)  # the sub-envs' single env: the same arguments
        elif isinstance(base, SyncVectorEnv):
            self._cores = [sub_env.unwrapped for sub_env in base.envs]
            self._rows = CoreRows(self._cores)
            self._check_sub_envs(base)
        else:
            raise TypeError(
                f"SafetyFilterVectorWrapper needs a native vector env (gym.make_vec(..., "
                f"vectorization_mode='vector_entry_point')) or a SyncVectorEnv of single envs, whose states it "
                f"reads each step; got {type(base).__name__}"
            )
        self._follows_actions = not self.action_chain.is_identity or self.sub_env_chains is not None
        mode = base.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self._next_step_autoreset = AutoresetMode(mode) == AutoresetMode.NEXT_STEP
        self._resetting = np.zeros(self.num_envs, dtype=bool)

    def _check_sub_envs(self, base: SyncVectorEnv) -> None:
        """One scenario in every sub-env, each one's wrappers followed or refused (naming the sub-env)."""
        first = self._cores[0]
        self.safety_filter.check_env(first)
        chains = []
        for index, (sub_env, core) in enumerate(zip(base.envs, self._cores, strict=True)):
            if type(core) is not type(first):
                raise ValueError(
                    f"sub-env {index} is a {type(core).__name__}, sub-env 0 a {type(first).__name__}: one filter "
                    "decides for sub-envs of one scenario"
                )
            try:
                chains.append(action_chain(sub_env))
            except ValueError as error:
                raise ValueError(f"sub-env {index} of the SyncVectorEnv: {error}") from error
        if not all(chain.is_identity for chain in chains):
            self.sub_env_chains = tuple(chains)

    # ----- the decision -----------------------------------------------------------------
    def beta_used(self) -> np.ndarray:
        """The β the filter queries now for every sub-env (N, p): the true one (adaptive) or the nominal one."""
        safety_filter = self.safety_filter
        if self._cores is not None:
            return np.stack([safety_filter.beta_used(core) for core in self._cores])
        if safety_filter.mode == "adaptive":
            return self.base_env.betas
        if safety_filter.nominal_beta is not None:
            return np.tile(safety_filter.nominal_beta, (self.num_envs, 1))
        return self.base_env.nominal_filter_betas()

    def decide(self, core_policy: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The filter's decision at the sub-envs' current states, without stepping: the actions to
        apply (N, a) for float32 policy actions (N, a) in the cores' units, and the per-env details."""
        if self._cores is not None:
            return self.safety_filter.filter(self._cores, core_policy, self._rows)
        base = self.base_env
        states, params = base.safety_states(), self.beta_used()
        return self.safety_filter.decide(states, params, core_policy, base.safety_horizon, self._rows)

    def _to_core(self, actions: np.ndarray) -> np.ndarray:
        """The cores' actions for actions in this wrapper's units, (N, a)."""
        if not self.action_chain.is_identity:
            actions = self.action_chain.to_core(actions)
        if self.sub_env_chains is not None:
            actions = np.stack([chain.to_core(a) for chain, a in zip(self.sub_env_chains, actions, strict=True)])
        return np.asarray(actions, dtype=np.float32)

    def _from_core(self, core_actions: np.ndarray) -> np.ndarray:
        """Actions in this wrapper's units that the wrappers below map to ``core_actions``, (N, a)."""
        if self.sub_env_chains is not None:
            core_actions = np.stack(
                [chain.from_core(a) for chain, a in zip(self.sub_env_chains, core_actions, strict=True)]
            )
        return self.action_chain.from_core(core_actions)

    # ----- Gymnasium API ----------------------------------------------------------------
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        shape = (self.num_envs, *self.single_action_space.shape)
        policy = np.asarray(actions, dtype=np.float32)
        if policy.size != math.prod(shape):
            raise ValueError(f"policy actions must have shape {shape}, got {policy.shape}")
        policy = policy.reshape(shape)
        if self._follows_actions:
            applied, details = self.decide(self._to_core(policy))
            overridden = details["filter_active"]
            passed_down = policy.copy()
            if overridden.any():
                passed_down[overridden] = self._from_core(applied)[overridden]
            applied_core = self._to_core(passed_down)
        else:
            applied, details = self.decide(policy)
            passed_down = applied_core = applied
        observations, rewards, terminated, truncated, infos = self.env.step(passed_down)

        live = ~self._resetting  # NEXT_STEP: the rows reset by this step ignored their action
        everyone = bool(live.all())
        beta_used = details["beta_used"]
        if not everyone:
            beta_used = np.where(live[:, None], beta_used, self.beta_used())
        active = details["filter_active"] if everyone else details["filter_active"] & live
        _put(infos, "filter_active", active, np.ones(self.num_envs, dtype=bool))
        no_safe = details["no_safe_action"] if everyone else details["no_safe_action"] & live
        _put(infos, "no_safe_action", no_safe, np.ones(self.num_envs, dtype=bool))
        _put(infos, "beta_used", beta_used, np.ones(self.num_envs, dtype=bool))
        stepped = {
            "value": details["value"],
            "margin": details["margin"],
            "invalid_action": details["invalid_action"],
            "outside_domain": details["outside_domain"],
            "policy_action": policy,
            "filtered_action": passed_down,
            "applied_action": applied_core,
        }
        for key, values in stepped.items():
            if not everyone:
                values = np.where(live.reshape(-1, *([1] * (values.ndim - 1))), values, np.zeros_like(values))
            _put(infos, key, values, live.copy())
        if self._next_step_autoreset:
            self._resetting = np.logical_or(terminated, truncated)
        return observations, rewards, terminated, truncated, infos

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        # read the mask first: a SyncVectorEnv takes "reset_mask" out of the options it is given
        mask = None if options is None else options.get("reset_mask")
        reset = np.ones(self.num_envs, dtype=bool) if mask is None else np.array(mask, dtype=bool)
        observations, infos = self.env.reset(seed=seed, options=options)
        self._resetting[reset] = False
        _put(infos, "filter_active", np.zeros(self.num_envs, dtype=bool), reset.copy())
        _put(infos, "no_safe_action", np.zeros(self.num_envs, dtype=bool), reset.copy())
        _put(infos, "beta_used", self.beta_used(), reset)
        return observations, infos


def _put(infos: dict[str, Any], key: str, values: np.ndarray, mask: np.ndarray) -> None:
    """A key as Gymnasium's vector envs give it: the array and its ``_key`` mask."""
    infos[key], infos[f"_{key}"] = values, mask
