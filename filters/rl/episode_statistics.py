"""The safety figures of each training episode, reported in the info of its final step.

:class:`SafetyEpisodeStats` wraps one env and :class:`VectorSafetyEpisodeStats` a vector env; both
add up an episode's cost, whether it failed (collision or crash), the fraction of steps the
filter overrode, whether it started inside the safe set, whether it stayed *recoverable* and
whether it succeeded, and put them in ``info["safety_episode"]`` when the episode ends (what
:class:`filters.rl.callbacks.SafetyLogger` logs). Both also subtract the optional intervention
penalty from the reward the learner sees.

An episode stops being recoverable, as the evaluation counts it
(:func:`filters.assurance.rollouts.run_batch`), once a β change puts its state inside the new
tube while it was outside the tube the old β predicted for now
(:func:`filters.guard.convention.entered_tube_by_beta_change`, both β mapped by the adaptive
filter's ``planning_beta``): no filter can save that episode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv, VectorWrapper

from filters.guard.convention import (
    CONVENTION_QUERY,
    SafetyConvention,
    entered_tube_by_beta_change,
    safety_convention,
)
from filters.guard.decision import SafetyFilter
from filters.model.value_function import ValueFunction
from filters.rl.vec_env import step_info
from safe_envs.vector import ParamVectorEnv

__all__ = ["SafetyEpisodeStats", "VectorSafetyEpisodeStats"]


class SafetyEpisodeStats(gym.Wrapper):
    """Accumulate an episode's safety figures and report them in the final step's ``info``.

    Also applies the optional intervention penalty to the reward the learner sees.
    """

    def __init__(
        self,
        env: gym.Env,
        failure_flag: str,
        intervention_penalty: float = 0.0,
        value_function: ValueFunction | None = None,
        success_flag: str = "goal_reached",
    ):
        super().__init__(env)
        self.failure_flag = failure_flag
        self.success_flag = success_flag
        self.intervention_penalty = float(intervention_penalty)
        self.value_function = value_function
        self._convention: SafetyConvention | None = None  # settled on the first reset, for this env
        self._plan: Any = None  # the adaptive filter's planning_beta for this env, settled with it
        self._reset_stats()

    def _reset_stats(self) -> None:
        self.cost, self.failure, self.filtered, self.steps = 0.0, False, 0, 0
        self.started_safe: bool | None = None
        self.recoverable: bool | None = None

    def reset(self, **kwargs):
        self._reset_stats()
        observation, info = self.env.reset(**kwargs)
        if self.value_function is not None:
            # does the safe set (the filter's default convention for this env, at the true β) hold the start?
            core = self.env.unwrapped
            if self._convention is None:
                self._convention = safety_convention(self.value_function, core)
                self._plan = _planning_beta(self.value_function, core)
            _, margin = self._convention.query(self.value_function, [core])
            self.started_safe = bool(self._convention.is_safe(margin[0]))
            self.recoverable = True
        return observation, info

    def step(self, action):
        core = self.env.unwrapped
        tracked = self.value_function is not None and self._convention is not None
        before = np.array(core.beta, dtype=np.float64) if tracked else None
        observation, reward, terminated, truncated, info = self.env.step(action)
        after = np.asarray(core.beta, dtype=np.float64)
        if tracked and self.recoverable and np.any(after != before):
            _, new = self._convention.query(self.value_function, [core], self._plan(after[None]))
            _, old = self._convention.query(self.value_function, [core], self._plan(before[None]), predicted=True)
            self.recoverable = not bool(entered_tube_by_beta_change(old, new)[0])
        self.steps += 1
        self.cost += float(info.get("cost", 0.0))
        self.failure |= bool(info.get(self.failure_flag, False))
        active = bool(info.get("filter_active", False))
        self.filtered += int(active)
        if active:
            reward -= self.intervention_penalty
        if terminated or truncated:
            info["safety_episode"] = {
                "cost": self.cost,
                "failure": self.failure,
                "filtered_fraction": self.filtered / self.steps,
                "started_safe": self.started_safe,
                "recoverable": self.recoverable,
                "success": bool(info.get(self.success_flag, False)),
            }
        return observation, reward, terminated, truncated, info


def _planning_beta(value_function: ValueFunction, core: Any) -> Any:
    """The map from β to the β the adaptive filter plans against on ``core``'s env (the
    evaluation's :func:`~filters.assurance.rollouts.start_verdict`): a β move the opponent can
    make by admitted inputs is no outside surprise."""
    verdict = SafetyFilter(value_function, mode="adaptive")
    verdict.check_env(core)
    return verdict.planning_beta


class VectorSafetyEpisodeStats(VectorWrapper):
    """:class:`SafetyEpisodeStats` for a vector env, in arrays: each sub-env's episode figures, and
    ``info["safety_episode"]`` (an object array masked to the sub-envs whose episode ended) with the
    same dict a single env's final step reports.

    The vector env must reset in the step that ends an episode (``SAME_STEP``) or be reset by the
    caller (``DISABLED``, ``reset(options={"reset_mask": ...})``), as
    :class:`~filters.rl.vec_env.VectorEnvAdapter` needs. Whether each episode started safe is one
    batched query over the sub-envs just reset.
    """

    def __init__(
        self,
        env: VectorEnv,
        failure_flag: str,
        intervention_penalty: float = 0.0,
        value_function: ValueFunction | None = None,
        success_flag: str = "goal_reached",
    ):
        super().__init__(env)
        mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        if mode == AutoresetMode.NEXT_STEP:
            raise ValueError(
                "VectorSafetyEpisodeStats needs a vector env with autoreset_mode 'SameStep' or 'Disabled', not NextStep"
            )
        self._same_step = mode == AutoresetMode.SAME_STEP
        self.failure_flag = failure_flag
        self.success_flag = success_flag
        self.intervention_penalty = float(intervention_penalty)
        self.value_function = value_function
        self._conventions: dict[int, SafetyConvention] = {}  # per sub-env (one for a native vector env)
        n = self.num_envs
        self.cost = np.zeros(n)
        self.failure = np.zeros(n, dtype=bool)
        self.filtered = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.started_safe = np.zeros(n, dtype=bool)
        self.recoverable = np.ones(n, dtype=bool)
        self._plan: Any = None  # the adaptive filter's planning_beta (native vector envs)

    @property
    def tracks_recoverable(self) -> bool:
        """Whether the episodes' recoverability is followed: a value function and a native vector env."""
        return self.value_function is not None and isinstance(self.env.unwrapped, ParamVectorEnv)

    def _start(self, rows: np.ndarray) -> None:
        """New episodes in ``rows``: clear their figures and ask whether the safe set holds each start."""
        self.cost[rows], self.failure[rows], self.filtered[rows], self.steps[rows] = 0.0, False, 0, 0
        self.recoverable[rows] = True
        vf = self.value_function
        if vf is None or not len(rows):
            return
        base = self.env.unwrapped
        if isinstance(base, ParamVectorEnv):
            # the filter's default convention for this env, at the true β, for all the rows in one query
            convention = self._convention_of(0, base.single_env)
            if self._plan is None:
                self._plan = _planning_beta(vf, base.single_env)
            margins = convention.vector_margins(vf.with_options(**CONVENTION_QUERY), base, rows, base.betas[rows])
            self.started_safe[rows] = convention.is_safe(margins)
        elif isinstance(base, SyncVectorEnv):
            for row in rows:
                core = base.envs[row].unwrapped
                convention = self._convention_of(int(row), core)
                self.started_safe[row] = bool(convention.is_safe(convention.query(vf, [core])[1][0]))
        else:
            raise TypeError(
                f"VectorSafetyEpisodeStats reads the states of a native vector env or a SyncVectorEnv, got "
                f"{type(base).__name__}"
            )

    def _convention_of(self, row: int, core: Any) -> SafetyConvention:
        """The filter's default convention for sub-env ``row`` (``core``), settled once."""
        if row not in self._conventions:
            self._conventions[row] = safety_convention(self.value_function, core)
        return self._conventions[row]

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")  # read first: a SyncVectorEnv pops it
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        observations, infos = self.env.reset(seed=seed, options=options)
        self._start(rows)
        return observations, infos

    def _step_values(self, infos: dict[str, Any], key: str, fill: Any, dtype: type) -> np.ndarray:
        found = step_info(infos, key)
        if found is None:
            return np.full(self.num_envs, fill, dtype=dtype)
        values, mask = found
        return np.where(mask, values, fill).astype(dtype)

    def _entered_tube(self, infos: dict[str, Any], ended: np.ndarray, before: np.ndarray, horizon: Any) -> np.ndarray:
        """The sub-envs whose β change in the last step put their state inside the new tube from
        outside the old one. A row whose episode ended and was reset in the same step is judged on
        its final state and β (``info["final_info"]``: ``state``, ``beta``), at the time-to-go its
        last decision used less one step."""
        base = self.env.unwrapped
        states = base.safety_states().copy()
        after = np.array(base.betas, dtype=np.float64)
        times = np.array(np.broadcast_to(horizon, (self.num_envs,)), dtype=np.float64) if horizon is not None else None
        if times is not None and isinstance(base.safety_horizon, np.ndarray):
            times = np.where(ended, np.maximum(times - base.dt, 0.0), base.safety_horizon)
        final = infos.get("final_info") if self._same_step else None
        judged = np.ones(self.num_envs, dtype=bool)
        if self._same_step and ended.any():
            final_state = None if final is None else final.get("state")
            final_beta = None if final is None else final.get("beta")
            for row in np.flatnonzero(ended):
                if final_state is None or final_beta is None or not final.get("_state", ended)[row]:
                    judged[row] = False
                    continue
                states[row] = np.asarray(final_state[row], dtype=np.float64)
                after[row] = np.asarray(final_beta[row], dtype=np.float64)
        rows = np.flatnonzero(judged & self.recoverable & np.any(after != before, axis=1))
        if not rows.size:
            return rows
        convention = self._convention_of(0, base.single_env)
        query = self.value_function.with_options(**CONVENTION_QUERY)
        at = None if times is None else times[rows]
        new = convention.margins(query.value(states[rows], self._plan(after[rows]), horizon=at))
        predicted = convention.predicted_horizon(at, query.horizon)
        old = convention.margins(query.value(states[rows], self._plan(before[rows]), horizon=predicted))
        return rows[entered_tube_by_beta_change(old, new)]

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        tracked = self.tracks_recoverable and self._plan is not None
        if tracked:
            base = self.env.unwrapped
            before = np.array(base.betas, dtype=np.float64)
            horizon = base.safety_horizon
            horizon = horizon.copy() if isinstance(horizon, np.ndarray) else horizon
        observations, rewards, terminated, truncated, infos = self.env.step(actions)
        ended = np.logical_or(terminated, truncated)
        if tracked:
            self.recoverable[self._entered_tube(infos, ended, before, horizon)] = False
        active = self._step_values(infos, "filter_active", False, bool)
        self.steps += 1
        self.cost += self._step_values(infos, "cost", 0.0, np.float64)
        self.failure |= self._step_values(infos, self.failure_flag, False, bool)
        self.filtered += active
        if self.intervention_penalty and active.any():
            rewards = rewards - self.intervention_penalty * active
        if ended.any():
            rows = np.flatnonzero(ended)
            success = self._step_values(infos, self.success_flag, False, bool)
            started = self.started_safe[rows].tolist() if self.value_function is not None else [None] * len(rows)
            recoverable = self.recoverable[rows].tolist() if self.tracks_recoverable else [None] * len(rows)
            figures = zip(
                rows.tolist(),
                self.cost[rows].tolist(),
                self.failure[rows].tolist(),
                (self.filtered[rows] / self.steps[rows]).tolist(),
                started,
                recoverable,
                success[rows].tolist(),
                strict=True,
            )
            episodes = np.full(self.num_envs, None, dtype=object)
            for row, cost, failure, filtered_fraction, started_safe, stayed, succeeded in figures:
                episodes[row] = {
                    "cost": cost,
                    "failure": failure,
                    "filtered_fraction": filtered_fraction,
                    "started_safe": started_safe,
                    "recoverable": stayed,
                    "success": succeeded,
                }
            infos["safety_episode"], infos["_safety_episode"] = episodes, ended.copy()
            if self._same_step:  # the rows already hold their next episodes
                self._start(rows)
        return observations, rewards, terminated, truncated, infos
