"""Stable-Baselines3's ``VecEnv`` over a Gymnasium vector env: one batched step for all N sub-envs.

:class:`VectorEnvAdapter` lets SB3 train on a native vector env
(``gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point")``), or on a
``SyncVectorEnv`` of single envs, with the vector wrappers above it
(:class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper`, an action rescale above the filter,
episode statistics). SB3's conventions hold:

- a sub-env whose episode ended is reset by the same step: the observation is the new episode's
  first, and its info holds ``terminal_observation`` (the ended episode's last);
- ``dones = terminated | truncated``; ``info["TimeLimit.truncated"]`` is ``truncated and not terminated``;
- infos are a list of N dicts, rewards float32;
- :meth:`reset` seeds from ``_seeds`` (:meth:`seed`) and passes ``_options`` (:meth:`set_options`),
  each used once.

**Autoreset.** The vector env must reset in the step that ends an episode: ``SAME_STEP``
(``autoreset_mode="SameStep"``, its ``info["final_obs"]`` and ``info["final_info"]`` are read) or
``DISABLED`` (the adapter resets the ended sub-envs with ``options={"reset_mask": dones}``).
Gymnasium's default, ``NEXT_STEP``, spends a step on each reset and is refused.

**Info.** The vector env reports a dict of arrays (``key`` and its mask ``_key``); where an episode
ended under ``SAME_STEP``, its step's keys sit in ``final_info`` and the top level holds the new
episode's reset info. Each sub-env's dict gets the step's value of each key it reports
(:func:`step_info`): by default only the safety signals (:data:`SAFETY_INFO_KEYS` and the event
flags, every boolean key with one value per sub-env), each converted with one ``tolist()`` per key;
``info_keys="all"`` copies every key, and a sequence names exactly the keys to copy.

**Attributes and methods** (``get_attr``, ``set_attr``, ``env_method``): a ``SyncVectorEnv``'s
sub-envs are reached one by one, as a ``DummyVecEnv`` reaches its envs, unless a vector layer has
the name. A native vector env has one object for all N sub-envs: its per-sub-env state arrays
(:attr:`~safe_envs.vector.ParamVectorEnv.state_fields` and ``steps``, which may be written by row;
``time``, ``betas`` and the generators, read-only) are read by row (copies); any other attribute is
the same for every index, and may be set, or a method called (once, its result returned for every
index), only for all sub-envs.
``render()`` draws what the vector env draws (a native env: sub-env 0).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv, VectorWrapper
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from safe_envs.vector import ParamVectorEnv

__all__ = ["SAFETY_INFO_KEYS", "VectorEnvAdapter", "step_info"]

#: the info keys the adapter copies by default, beside the event flags: the env's cost and
#: clearance, the filter's override and the action applied (which an off-policy learner stores),
#: and the episode's safety figures
SAFETY_INFO_KEYS = (
    "cost",
    "clearance",
    "filter_active",
    "applied_action",
    "agent_applied_action",
    "safety_episode",
)
#: a native vector env's per-sub-env attributes besides its state fields
_ROW_ATTRIBUTES = frozenset({"steps", "time", "betas", "np_randoms", "np_random_seeds"})


def step_info(infos: dict[str, Any], key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The values of ``key`` for the step just taken, (N, …), and their mask (N,), or None where no
    sub-env reports it: for a sub-env whose episode ended under ``SAME_STEP`` autoreset, from
    ``final_info``; for the others, from the top level."""
    top = infos.get(key)
    final = infos.get("final_info")
    ended = None if final is None else final.get(key)
    if ended is None:
        return None if top is None else (top, infos[f"_{key}"])
    ended_mask = final[f"_{key}"]
    if top is None:
        return ended, ended_mask
    shape = (-1,) + (1,) * (np.ndim(top) - 1)
    values = np.where(ended_mask.reshape(shape), ended, top)
    return values, ended_mask | (infos[f"_{key}"] & ~infos["_final_info"])


def _per_env(values: np.ndarray) -> list[Any]:
    """One entry per sub-env: Python scalars for a 1-D numeric array, rows (views) otherwise."""
    if values.ndim == 1 and values.dtype != object:
        return values.tolist()
    return list(values)


class VectorEnvAdapter(VecEnv):
    """SB3's ``VecEnv`` over a Gymnasium ``VectorEnv`` that autoresets in the same step (or not at all).

    ``VectorEnvAdapter(envs, info_keys="safety")``; see the module docstring for the conventions,
    the info it copies and how attributes are reached. Wrap it in SB3's ``VecMonitor`` for the
    Monitor statistics (``ep_info_buffer``).
    """

    def __init__(self, env: VectorEnv, info_keys: str | Sequence[str] = "safety"):
        if not isinstance(env, VectorEnv):
            raise TypeError(f"VectorEnvAdapter wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        if mode == AutoresetMode.NEXT_STEP:
            raise ValueError(
                "VectorEnvAdapter needs a vector env that resets in the step that ends an episode, as SB3 expects: "
                "build it with autoreset_mode='SameStep' (gym.make_vec(..., autoreset_mode='SameStep') for a native "
                "vector env, vector_kwargs={'autoreset_mode': 'SameStep'} for a SyncVectorEnv) or 'Disabled'; "
                "NEXT_STEP spends a step on each reset"
            )
        if isinstance(info_keys, str):
            if info_keys not in ("safety", "all"):
                raise ValueError(f"info_keys must be 'safety', 'all' or a sequence of keys, got {info_keys!r}")
            self._info_keys: tuple[str, ...] | str = info_keys
        else:
            self._info_keys = tuple(info_keys)
        self.env = env
        self.autoreset_mode = mode
        self._actions: np.ndarray | None = None
        self._keys_by_layout: dict[tuple, tuple[str, ...]] = {}
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self.metadata = {**env.metadata, "render_modes": self.metadata["render_modes"]}

    # ----- what sits below --------------------------------------------------------------
    @property
    def layers(self) -> list[VectorEnv]:
        """The vector wrappers from the top down, then the vector env itself."""
        layers, env = [self.env], self.env
        while isinstance(env, VectorWrapper):
            env = env.env
            layers.append(env)
        return layers

    @property
    def sub_envs(self) -> list[gym.Env] | None:
        """A ``SyncVectorEnv``'s single envs, or None for a native vector env."""
        base = self.env.unwrapped
        return list(base.envs) if isinstance(base, SyncVectorEnv) else None

    # ----- the SB3 API ------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        """Reset every sub-env with the seeds of :meth:`seed` and the options of :meth:`set_options` (once)."""
        seeds = None if all(seed is None for seed in self._seeds) else list(self._seeds)
        options = self._reset_options_dict()
        observations, infos = self.env.reset(seed=seeds, options=options)
        self.reset_infos = self._convert(infos, self._keys(infos))
        self._reset_seeds()
        self._reset_options()
        return observations

    def _reset_options_dict(self) -> dict[str, Any] | None:
        first = self._options[0]
        if any(options != first for options in self._options[1:]):
            raise ValueError(
                "a Gymnasium vector env takes one options dict for all its sub-envs; set_options() was given "
                f"different options per sub-env: {self._options}"
            )
        return dict(first) if first else None

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        observations, rewards, terminated, truncated, infos = self.env.step(actions)
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        any_done = bool(dones.any())
        if any_done and self.autoreset_mode == AutoresetMode.DISABLED:
            observations, infos = self._reset_ended(observations, infos, dones)
        keys = self._keys(infos)
        per_env = self._convert(infos, keys, timeouts=truncated & ~terminated)
        if any_done:
            final_obs = infos["final_obs"]
            for env in np.flatnonzero(dones):
                per_env[env]["terminal_observation"] = final_obs[env]
                self.reset_infos[env] = self._reset_info(infos, keys, env)
        return observations, np.asarray(rewards, dtype=np.float32), dones, per_env

    def _reset_ended(self, observations: VecEnvObs, infos: dict, dones: np.ndarray) -> tuple[VecEnvObs, dict]:
        """DISABLED autoreset: keep the ended episodes' last observations, reset them, and lay the
        infos out as SAME_STEP does (the step's info in ``final_info``, the reset's on top)."""
        final_obs = np.full(self.num_envs, None, dtype=object)
        for env in np.flatnonzero(dones):
            final_obs[env] = _row(observations, env)
        new_observations, reset_infos = self.env.reset(options={"reset_mask": dones.copy()})
        final_info = {key: (value & dones if key.startswith("_") else value) for key, value in infos.items()}
        merged = dict(infos)
        for key in [k for k in reset_infos if not k.startswith("_")]:
            values, mask = reset_infos[key], reset_infos[f"_{key}"]
            if key in merged:
                shape = (-1,) + (1,) * (np.ndim(values) - 1)
                merged[key] = np.where(mask.reshape(shape), values, merged[key])
                merged[f"_{key}"] = merged[f"_{key}"] | mask
            else:
                merged[key], merged[f"_{key}"] = values, mask
        merged["final_obs"], merged["_final_obs"] = final_obs, dones.copy()
        merged["final_info"], merged["_final_info"] = final_info, dones.copy()
        return new_observations, merged

    # ----- the info ---------------------------------------------------------------------
    def _keys(self, infos: dict[str, Any]) -> tuple[str, ...]:
        """The keys each sub-env's dict gets (from the top level and ``final_info``), found once
        for each layout of the info."""
        if not isinstance(self._info_keys, str):
            return self._info_keys
        final = infos.get("final_info")
        layout = (tuple(infos), None if final is None else tuple(final))
        keys = self._keys_by_layout.get(layout)
        if keys is None:
            if len(self._keys_by_layout) >= 64:  # layouts are few; this bounds an env whose keys vary
                self._keys_by_layout.clear()
            keys = self._keys_by_layout[layout] = self._find_keys(infos, final)
        return keys

    def _find_keys(self, infos: dict[str, Any], final: dict[str, Any] | None) -> tuple[str, ...]:
        names = set(infos)
        if final is not None:
            names |= set(final)
        names -= {"final_obs", "final_info"}
        if self._info_keys == "all":
            return tuple(sorted(name for name in names if not name.startswith("_")))
        sources = (infos, final) if final is not None else (infos,)
        flags = {
            name
            for source in sources
            for name, values in source.items()
            if not name.startswith("_")
            and isinstance(values, np.ndarray)
            and values.dtype == np.bool_
            and values.ndim == 1
        }
        return tuple(name for name in SAFETY_INFO_KEYS if name in names) + tuple(sorted(flags - set(SAFETY_INFO_KEYS)))

    def _convert(
        self, infos: dict[str, Any], keys: Sequence[str], timeouts: np.ndarray | None = None
    ) -> list[dict[str, Any]]:
        """Per-sub-env dicts of ``keys`` (each where its mask holds) and ``TimeLimit.truncated``."""
        names, columns, partial = [], [], []
        if timeouts is not None:
            names.append("TimeLimit.truncated")
            columns.append(timeouts.tolist())
        for key in keys:
            found = step_info(infos, key)
            if found is None:
                continue
            values, mask = found
            count = np.count_nonzero(mask)  # a fraction of mask.all()'s cost
            if count == self.num_envs:
                names.append(key)
                columns.append(_per_env(values))
            elif count:
                partial.append((key, values, mask))
        per_env = [dict(zip(names, row, strict=True)) for row in zip(*columns, strict=True)] if columns else None
        if per_env is None:
            per_env = [{} for _ in range(self.num_envs)]
        for key, values, mask in partial:
            for env in np.flatnonzero(mask):
                value = values[env]
                per_env[env][key] = value.item() if isinstance(value, np.generic) else value
        return per_env

    def _reset_info(self, infos: dict[str, Any], keys: Sequence[str], env: int) -> dict[str, Any]:
        """The reset info of sub-env ``env`` after its autoreset: the top-level values of the keys
        whose step values went to ``final_info``."""
        final = infos["final_info"]
        reset_info = {}
        for key in keys:
            if key in final and key in infos and infos[f"_{key}"][env]:
                value = infos[key][env]
                reset_info[key] = value.item() if isinstance(value, np.generic) else value
        return reset_info

    # ----- attributes and methods -------------------------------------------------------
    def _layer_with(self, name: str) -> VectorEnv | None:
        for layer in self.layers:
            if hasattr(layer, name):
                return layer
        return None

    def _is_row_attribute(self, name: str) -> bool:
        base = self.env.unwrapped
        return isinstance(base, ParamVectorEnv) and (name in base.state_fields or name in _ROW_ATTRIBUTES)

    def _covers_all(self, indices: VecEnvIndices) -> bool:
        return sorted(self._get_indices(indices)) == list(range(self.num_envs))

    def _sub_envs_having(self, kind: str, name: str) -> list[Any]:
        """The single sub-envs, to look ``name`` up in; an AttributeError naming it where there are none."""
        if self.sub_envs is None:
            raise AttributeError(f"{type(self.env).__name__} and its vector wrappers have no {kind} {name!r}")
        return self.sub_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute for each sub-env in ``indices`` (see the module docstring)."""
        indices = list(self._get_indices(indices))
        layer = self._layer_with(attr_name)
        if layer is None:
            sub_envs = self._sub_envs_having("attribute", attr_name)
            return [sub_envs[i].get_wrapper_attr(attr_name) for i in indices]
        value = getattr(layer, attr_name)
        if self._is_row_attribute(attr_name):
            return [value[i].copy() if isinstance(value[i], np.ndarray) else value[i] for i in indices]
        return [value for _ in indices]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute for the sub-envs in ``indices`` (see the module docstring)."""
        indices = list(self._get_indices(indices))
        layer = self._layer_with(attr_name)
        if self._is_row_attribute(attr_name) and layer is not None:
            base = self.env.unwrapped
            if attr_name not in base.state_fields and attr_name != "steps":
                raise AttributeError(f"{attr_name!r} of {type(base).__name__} is read-only (it is computed)")
            getattr(base, attr_name)[indices] = value
            return
        sub_envs = self.sub_envs
        if layer is None and sub_envs is not None:
            for i in indices:
                setattr(sub_envs[i], attr_name, value)
            return
        if sorted(indices) != list(range(self.num_envs)):
            raise ValueError(
                f"{attr_name!r} belongs to the vector env as a whole ({type(self.env.unwrapped).__name__}): it can be "
                "set for all sub-envs only (indices=None)"
            )
        setattr(self.env if layer is None else layer, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call the method for the sub-envs in ``indices`` (see the module docstring)."""
        indices = list(self._get_indices(indices))
        layer = self._layer_with(method_name)
        if layer is None:
            sub_envs = self._sub_envs_having("method", method_name)
            return [sub_envs[i].get_wrapper_attr(method_name)(*method_args, **method_kwargs) for i in indices]
        if sorted(indices) != list(range(self.num_envs)):
            raise ValueError(
                f"{method_name!r} is a method of the vector env as a whole ({type(self.env.unwrapped).__name__}): it "
                "acts on all sub-envs, so call it with indices=None"
            )
        result = getattr(layer, method_name)(*method_args, **method_kwargs)
        return [result for _ in indices]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Whether a vector layer, or each sub-env of a ``SyncVectorEnv``, is wrapped in ``wrapper_class``."""
        indices = list(self._get_indices(indices))
        if any(isinstance(layer, wrapper_class) for layer in self.layers):
            return [True for _ in indices]
        sub_envs = self.sub_envs
        if sub_envs is None:
            return [False for _ in indices]
        return [is_wrapped(sub_envs[i], wrapper_class) for i in indices]

    # ----- drawing and closing ----------------------------------------------------------
    def get_images(self) -> Sequence[np.ndarray | None]:
        """The vector env's frames: one per sub-env of a ``SyncVectorEnv``, sub-env 0's alone for a native env."""
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but get_images() needs 'rgb_array'", stacklevel=2)
            return [None for _ in range(self.num_envs)]
        frames = self.env.render()
        if isinstance(frames, (tuple, list)):
            return list(frames)
        return [frames]

    def close(self) -> None:
        self.env.close()


def _row(observations: VecEnvObs, env: int) -> Any:
    """Sub-env ``env``'s observation (a copy) from a batch (an array or a dict of arrays)."""
    if isinstance(observations, dict):
        return {key: value[env].copy() for key, value in observations.items()}
    return observations[env].copy()
