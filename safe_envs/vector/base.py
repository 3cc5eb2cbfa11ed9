"""The shared core of the native vector envs: N episodes of one scenario, stepped as arrays.

``gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)`` builds a
:class:`ParamVectorEnv` subclass with the single env's keyword arguments. It holds each
sub-env's state as one row of arrays named like the single env's attributes (``relative``
(N, 3), ``beta`` (N, p), ``steps`` (N,), …).

**How it is derived from the single env.** The vector env builds one single env (``single_env``)
from the same arguments and takes from it everything but the per-step arithmetic:

- spaces, constants, the system description, the checked reset options and the opponent;
- every reset: sub-env i's reset *is* the single env's ``reset``, run with sub-env i's generator;
  the state it leaves is copied into row i, its observation and info are returned as they are;
- the β schedules: each episode's draw is the single env's schedule's, evaluated for all rows at
  once (:mod:`safe_envs.vector.schedules`);
- ``render()``: sub-env 0's state is loaded into a second single env (``screen_env``), which
  draws it.

A step is batched: the dynamics, input sets, target and angle wrap are the system description's,
called on (M, n) arrays where the single env calls them on (n,); the worst-case opponent is one
value-function query for every sub-env (:mod:`safe_envs.vector.opponents`). The rest of the step
(reward, events, observation, info: some twenty lines per scenario) is written again in array
form, with the single env's operations in the same order.

**The trade-off.** One batched core that the single env also called with N = 1 would leave no
second copy of that glue, but every single-env step would then pay numpy's per-call cost on one-row
arrays (the single envs step on Python floats where that is faster), and its arithmetic would
change wherever it calls Python's ``math``, which the recorded filter decisions pin. So the single
envs stay as they are, and ``tests/test_native_vector_envs.py`` holds each scenario's vector env to
N single envs (a ``SyncVectorEnv`` seeded alike), step by step across episode ends, for every
opponent and schedule kind: the glue cannot drift unnoticed.

**Same episodes.** Sub-env i seeded with ``seed + i`` runs the episodes of a single env reset with
that seed. States, observations, rewards and flags are the same bits except where the single env
calls ``math.atan2`` or ``math.hypot`` on Python floats (Air3D's distance and pure pursuit,
three-vehicle pure pursuit, the rocket's pad distance, the arc-pursuit walker): numpy's versions
round differently by at most one ulp, so those values, and what follows from them, agree within
1e-9. Random draws made during a step (random pursuers, the walker's von Mises heading) come from
each sub-env's own generator in turn, about a microsecond per sub-env, because a batched draw
from one generator would give other episodes.

**Resets** cost what the single env's reset costs, one sub-env at a time: where episodes are
short (random actions in the three-vehicle game end about one episode in a hundred steps) they
take most of a step.

**Autoreset** follows Gymnasium 1.x (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default),
``SAME_STEP`` (``info["final_obs"]``, ``info["final_info"]``) or ``DISABLED`` (reset with
``options={"reset_mask": mask}``). ``info`` is a dict of arrays with ``_key`` masks, as a
``SyncVectorEnv`` of the single envs returns it.

**Safety interface** (the batched form of :class:`safe_envs.core.SafetyInterfaceMixin`, for a
vector safety filter): :meth:`safety_states` (N, n); :attr:`betas` (N, p), the true β;
:meth:`nominal_filter_betas` (N, p); :attr:`safety_horizon` (float, None for the model's horizon,
or (N,) where it differs per sub-env); :attr:`safety_offset`, :attr:`tube_is_unsafe`,
:attr:`action_is_control`, :attr:`reaction_margin`, :attr:`motion_model` as the single env has
them; :meth:`motion_states` (N, d); :meth:`actions_from_gradients`;
``single_action_space``/``action_space``; ``system``.

**The adversary's channel** (:mod:`safe_envs.vector.adversary`): the disturbance, β and the
filter's time-to-go set by a caller between steps, for the falsifier's closed loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safe_envs.core import ParamEnv
from safe_envs.deprecation import renamed_attribute, renamed_method
from safe_envs.opponents import ValueFunctionOpponent
from safe_envs.rendering import warn_no_render_mode
from safe_envs.vector.adversary import AdversaryChannel
from safe_envs.vector.opponents import BatchedOpponent, batched_opponent
from safe_envs.vector.schedules import ScheduleBatch

StepRows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]


class ParamVectorEnv(AdversaryChannel, VectorEnv):
    """N sub-envs of one scenario in arrays; see the module docstring.

    A scenario subclass sets ``single_env_class``, ``state_fields`` (the single env's attributes
    that make up one episode's state, with their shapes), ``opponent_rules`` (batched forms of its
    opponent classes) and implements :meth:`_step_rows` and :meth:`safety_states`.
    """

    single_env_class: type[ParamEnv]
    #: the single env's per-episode state: attribute → shape of one sub-env's value (() for a scalar)
    state_fields: Mapping[str, tuple[int, ...]] = {}
    #: the state fields that are booleans
    bool_fields: frozenset[str] = frozenset()
    #: batched opponents by the single env's opponent class
    opponent_rules: Mapping[type, BatchedOpponent] = {}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **env_kwargs: Any,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            choices = [mode.value for mode in AutoresetMode]
            raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; expected one of {choices}") from None
        self.single_env = self.single_env_class(**env_kwargs)
        env = self.single_env
        # a second single env shows sub-env 0, so that the resets of the first never draw
        self.screen_env = None if render_mode is None else self.single_env_class(render_mode=render_mode, **env_kwargs)
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.metadata = {**env.metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space = env.observation_space
        self.single_action_space = env.action_space
        self.observation_space = batch_space(env.observation_space, self.num_envs)
        self.action_space = batch_space(env.action_space, self.num_envs)
        self.system = env.system
        self.dt = env.dt
        self.max_steps = env.max_steps
        self.nominal_beta = env.nominal_beta.copy()

        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        for name, shape in self.state_fields.items():
            dtype = bool if name in self.bool_fields else np.float64
            setattr(self, name, np.zeros((self.num_envs, *shape), dtype=dtype))
        self.schedules = ScheduleBatch(env.schedule, self.num_envs, self.dt, self.max_steps)
        self.opponents = batched_opponent(getattr(env, "opponent", None), self.opponent_rules)
        self._generators: list[np.random.Generator | None] = [None] * self.num_envs
        self._generator_seeds: list[int | None] = [None] * self.num_envs
        self._autoreset_envs = np.zeros(self.num_envs, dtype=bool)
        self._observations = np.zeros(self.observation_space.shape, dtype=np.float32)
        self._has_reset = False
        self._open_adversary_channel()

    # ----- what a scenario implements ---------------------------------------------------
    def _step_rows(self, rows: np.ndarray, actions: np.ndarray) -> StepRows:
        """Step the sub-envs ``rows`` (M,) with checked actions (M, a) as the single env's ``_step``
        does; update their state arrays and return (obs, reward, terminated, truncated, info) for
        them, each of leading dimension M (info: a dict of arrays)."""
        raise NotImplementedError

    def safety_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The sub-envs' states in the value function's coordinates, (M, n) (all N by default)."""
        raise NotImplementedError

    # ----- the sub-envs' state and the single env ---------------------------------------
    @property
    def time(self) -> np.ndarray:
        """Each sub-env's simulated time, steps · dt, (N,)."""
        return self.steps * self.dt

    @property
    def np_randoms(self) -> tuple[np.random.Generator | None, ...]:
        """Each sub-env's generator (None before its first reset)."""
        return tuple(self._generators)

    @property
    def np_random_seeds(self) -> tuple[int | None, ...]:
        """The seed each sub-env's generator was made from (as a single env's ``np_random_seed``)."""
        return tuple(self._generator_seeds)

    def generators(self, rows: np.ndarray) -> list[np.random.Generator]:
        """The generators of the sub-envs ``rows``, for draws a step makes per sub-env."""
        return [self._generators[env] for env in rows]

    def capture_single_env(self, env: int) -> None:
        """Copy the single env's episode state into row ``env``."""
        for name in self.state_fields:
            getattr(self, name)[env] = getattr(self.single_env, name)
        self.steps[env] = self.single_env.steps

    def load_single_env(self, env: int, single: ParamEnv | None = None) -> ParamEnv:
        """Put sub-env ``env``'s state (and generator) into the single env (or ``single``) and return it."""
        single = self.single_env if single is None else single
        for name, shape in self.state_fields.items():
            value = getattr(self, name)[env]
            if shape == ():
                value = bool(value) if name in self.bool_fields else float(value)
            else:
                value = value.copy()
            setattr(single, name, value)
        single.steps = int(self.steps[env])
        if self._generators[env] is not None:
            single.np_random = self._generators[env]
        return single

    def _reset_env(self, env: int, seed: int | None, options: Mapping[str, Any] | None) -> tuple[np.ndarray, dict]:
        """Sub-env ``env``'s reset: the single env's own, with this sub-env's generator (made from
        ``seed`` where one is given, as ``Env.reset(seed=...)`` makes it)."""
        if seed is not None or self._generators[env] is None:
            self._generators[env], self._generator_seeds[env] = seeding.np_random(seed)
        single = self.single_env
        single.np_random = self._generators[env]
        observation, info = single.reset(options=options)  # no seed: it keeps the generator just given
        self.capture_single_env(env)
        self.schedules.capture(env)
        capture_opponent = getattr(self.opponents, "capture", None)
        if capture_opponent is not None:
            capture_opponent(env)
        return observation, info

    # ----- Gymnasium API ----------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs (or those in ``options["reset_mask"]``); ``seed`` as SyncVectorEnv reads it.

        An int seeds sub-env i with ``seed + i``; a list gives one seed (or None) per sub-env.
        The other options go to every sub-env, checked as the single env checks them.
        """
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
            seeds = [int(seed) + i for i in range(self.num_envs)]
        elif seed is None:
            seeds = [None] * self.num_envs
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"a list of seeds must have num_envs={self.num_envs} entries, got {len(seeds)}")
        options = dict(options) if options is not None else {}
        mask = self._reset_mask(options.pop("reset_mask", None))
        rows = np.flatnonzero(mask)
        observations = self._observations.copy()  # the sub-envs outside a reset_mask keep theirs
        infos: dict[str, Any] = {}
        for env in rows:
            observations[env], info = self._reset_env(int(env), seeds[env], options)
            infos = self._add_info(infos, info, int(env))
        self._autoreset_envs[rows] = False
        self._observations = observations
        self._has_reset = True
        if self.render_mode == "human":
            self.render()
        return observations.copy(), infos

    def _reset_mask(self, mask: Any) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not isinstance(mask, np.ndarray):
            raise TypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
        if mask.shape != (self.num_envs,):
            raise ValueError(f"`options['reset_mask']` must have shape `({self.num_envs},)`, got {mask.shape}")
        if mask.dtype != np.bool_:
            raise TypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
        if not np.any(mask):
            raise ValueError(f"`options['reset_mask']` must contain at least one True value, got {mask}")
        if not self._has_reset and not np.all(mask):
            raise gym.error.ResetNeeded("the first reset() must reset every sub-env (no reset_mask)")
        return mask

    def _check_actions(self, actions: Any) -> np.ndarray:
        shape = (self.num_envs,) + self.single_action_space.shape
        try:
            values = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numeric with shape {shape}, got {actions!r}") from None
        if values.size != int(np.prod(shape)):
            raise ValueError(f"actions must have shape {shape}, got {values.shape}")
        values = values.reshape(shape)
        finite = np.all(np.isfinite(values.reshape(self.num_envs, -1)), axis=1)
        if not np.all(finite):
            raise ValueError(f"actions of sub-envs {np.flatnonzero(~finite).tolist()} contain NaN or infinite values")
        return values

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every sub-env (or its autoreset), batched."""
        if not self._has_reset:
            raise gym.error.ResetNeeded("Cannot call step() before calling reset()")
        actions = self._check_actions(actions)
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and np.any(self._autoreset_envs):
            ended = np.flatnonzero(self._autoreset_envs).tolist()
            raise RuntimeError(
                f"sub-envs {ended} have ended their episodes; with autoreset_mode DISABLED reset them first "
                "(reset(options={'reset_mask': mask}))"
            )
        resetting = self._autoreset_envs if mode == AutoresetMode.NEXT_STEP else np.zeros(self.num_envs, dtype=bool)
        rows = np.flatnonzero(~resetting)

        observations = np.zeros(self.observation_space.shape, dtype=np.float32)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        if len(rows):
            step_obs, step_rewards, step_terminated, step_truncated, step_info = self._step_rows(rows, actions[rows])
            observations[rows] = step_obs
            rewards[rows], terminated[rows], truncated[rows] = step_rewards, step_terminated, step_truncated
            self._place_info(infos, step_info, rows)
        if mode == AutoresetMode.SAME_STEP:
            self._reset_ended(rows, terminated | truncated, observations, infos)
        for env in np.flatnonzero(resetting):
            observations[env], info = self._reset_env(int(env), None, None)
            infos = self._add_info(infos, info, int(env))
        if mode == AutoresetMode.SAME_STEP:
            self._autoreset_envs = np.zeros(self.num_envs, dtype=bool)
        else:  # sub-envs held past their episodes' ends never autoreset (the adversary's channel)
            self._autoreset_envs = (terminated | truncated) & (not self.episodes_held)
        self._observations = observations
        if self.render_mode == "human":
            self.render()
        return observations.copy(), rewards, terminated, truncated, infos

    def _reset_ended(self, rows: np.ndarray, ended: np.ndarray, observations: np.ndarray, infos: dict) -> None:
        """SAME_STEP: keep the last observation and info of each ended episode, then reset it."""
        done = np.flatnonzero(ended)
        if not len(done):
            return
        final_obs = np.full(self.num_envs, None, dtype=object)
        for env in done:
            final_obs[env] = observations[env].copy()
        final_info: dict[str, Any] = {}
        for key in list(infos):
            if key.startswith("_"):
                continue
            values, mask = infos[key], infos[f"_{key}"]
            kept = np.full(self.num_envs, None, dtype=object) if values.dtype == object else np.zeros_like(values)
            kept_mask = np.zeros(self.num_envs, dtype=bool)
            kept[done], kept_mask[done] = values[done], mask[done]
            final_info[key], final_info[f"_{key}"] = kept, kept_mask
            # the ended sub-envs report their reset's info at the top level, as SyncVectorEnv does
            values[done] = None if values.dtype == object else 0
            mask[done] = False
            if not np.any(mask):
                del infos[key], infos[f"_{key}"]
        infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
        infos["final_info"], infos["_final_info"] = final_info, ended.copy()
        for env in done:
            observations[env], info = self._reset_env(int(env), None, None)
            self._add_info(infos, info, int(env))

    def _place_info(self, infos: dict[str, Any], step_info: Mapping[str, np.ndarray], rows: np.ndarray) -> None:
        """Batched info of the sub-envs ``rows`` into full-length arrays with ``_key`` masks."""
        everyone = len(rows) == self.num_envs
        for key, values in step_info.items():
            if everyone:
                infos[key], infos[f"_{key}"] = values, np.ones(self.num_envs, dtype=bool)
                continue
            if values.dtype == object:
                array = np.full(self.num_envs, None, dtype=object)
            else:
                array = np.zeros((self.num_envs,) + values.shape[1:], dtype=values.dtype)
            mask = np.zeros(self.num_envs, dtype=bool)
            array[rows], mask[rows] = values, True
            infos[key], infos[f"_{key}"] = array, mask

    def render(self) -> np.ndarray | None:
        """Sub-env 0, drawn by the single env: an RGB array ("rgb_array") or a window ("human")."""
        if self.render_mode is None:
            warn_no_render_mode(self, "render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if not self._has_reset:
            raise gym.error.ResetNeeded("Cannot call render() before calling reset()")
        return self.load_single_env(0, self.screen_env).render()

    def close_extras(self, **kwargs: Any) -> None:
        """Close the window (or off-screen surface) of sub-env 0's drawing."""
        if self.screen_env is not None:
            self.screen_env.close()

    # ----- the batched safety interface -------------------------------------------------
    @property
    def betas(self) -> np.ndarray:
        """The true β of every sub-env, (N, p) (a copy)."""
        return self.beta.copy()

    def nominal_filter_betas(self) -> np.ndarray:
        """The parameters a nominal filter assumes, (N, p): the nominal β by default."""
        return np.tile(self.nominal_beta, (self.num_envs, 1))

    @property
    def safety_horizon(self) -> float | np.ndarray | None:
        """Time-to-go at which a filter queries V: the single env's (None: the model's horizon)."""
        return self.held_safety_horizon(self.single_env.safety_horizon)

    @property
    def predicted_tube_step(self) -> float | None:
        """Time (s) by which the tube a previous β predicts for now is longer (the single env's; None: 0)."""
        return getattr(self.single_env, "predicted_tube_step", None)

    @property
    def safety_offset(self) -> float:
        """Subtracted from V before comparing with the threshold (the single env's)."""
        return self.single_env.safety_offset

    @property
    def tube_is_unsafe(self) -> bool | None:
        """Whether a filter keeps out of {V ≤ 0} (the single env's; None: by the problem)."""
        return self.single_env.tube_is_unsafe

    @property
    def action_is_control(self) -> bool:
        """Whether the action is the system's control (the single env's)."""
        return self.single_env.action_is_control

    @property
    def reaction_margin(self) -> float:
        """Added to a filter's default threshold (the single env's)."""
        return getattr(self.single_env, "reaction_margin", 0.0)

    @property
    def motion_model(self) -> Any:
        """The agent's own motion model where the tube describes something else (the single env's)."""
        return getattr(self.single_env, "motion_model", None)

    def motion_states(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The agents' own states that ``motion_model`` predicts from, (M, d)."""
        raise NotImplementedError(f"{type(self).__name__} has no motion model")

    @property
    def value_function(self) -> Any:
        """The value function the env was given (for its opponent and drawing), or None."""
        return getattr(self.single_env, "value_function", None)

    @property
    def opponent_mode(self) -> str:
        """The opponent's kind, as the single env names it."""
        return self.single_env.opponent_mode

    pursuer_mode = renamed_attribute("pursuer_mode", "opponent_mode")  # 0.1's name, removed in 0.3
    nominal_params_batch = renamed_method("nominal_params_batch", "nominal_filter_betas")  # likewise

    @property
    def worst_case(self) -> bool:
        """Whether the opponent plays the value function's worst case."""
        return isinstance(getattr(self.single_env, "opponent", None), ValueFunctionOpponent)

    def control_to_actions(self, controls: np.ndarray) -> np.ndarray:
        """The system's controls (N, m) as actions (N, a) (identity by default)."""
        return np.asarray(controls, dtype=np.float32).reshape((len(controls),) + self.single_action_space.shape)

    def actions_from_gradients(self, gradients: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The safe action implied by ∇V at each sub-env's state, (N, a): the optimal control by default."""
        params = np.asarray(params, dtype=np.float64)
        controls = self.system.optimal_control(self.safety_states(), np.asarray(gradients, dtype=np.float64), params)
        space = self.single_action_space
        return np.clip(self.control_to_actions(controls), space.low, space.high)

    def _all_rows(self, rows: np.ndarray | None) -> np.ndarray | slice:
        return slice(None) if rows is None else rows
