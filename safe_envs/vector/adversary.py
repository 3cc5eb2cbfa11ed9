"""The adversary's channel into a native vector env: what a falsifier sets between two steps.

The human–robot env's ``"external"`` walker takes its heading from the caller
(``set_adversary_inputs``). Every vector env offers the same for its scenario's other inputs, so
that one engine, the vector env under ``SafetyFilterVectorWrapper``, steps every filtered closed
loop, the falsifier's included:

- :meth:`AdversaryChannel.set_adversary_inputs`: the disturbance (N, k) of the next steps in place
  of the opponent (saturated by the system's disturbance set, as the opponent's moves are);
- :meth:`AdversaryChannel.set_adversary_betas`: β (N, p) from now on, in place of the schedule;
- :meth:`AdversaryChannel.hold_safety_horizon`: the time-to-go a filter queries V at;
- :meth:`AdversaryChannel.hold_episodes`: the sub-envs step on past their episodes' ends (a
  closed loop of a fixed horizon), with no autoreset;
- :meth:`AdversaryChannel.place` and :meth:`AdversaryChannel.system_states`: the system's state
  (the one its dynamics integrate) written and read for all sub-envs at once, after one reset for
  all (:meth:`AdversaryChannel.reset_alike`).

``None`` hands each channel back to the env (its opponent, schedule, own time-to-go).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding

__all__ = ["AdversaryChannel"]


def _rows_of(name: str, values: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``values`` as a finite float64 array of ``shape``, or a ValueError naming ``name``."""
    try:
        array = np.array(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric with shape {shape}, got {values!r}") from None
    if array.shape != shape:
        raise ValueError(f"{name} takes one row per sub-env, shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


class AdversaryChannel:
    """The adversary's channel of a :class:`~safe_envs.vector.ParamVectorEnv` (module docstring)."""

    #: the state field that holds the system's state (``system_states``, ``place``); None where
    #: the env integrates no such state (the human–robot env, whose system is the human's FRT)
    system_state_field: str | None = "state"
    #: whether β follows a schedule (False where the env derives it, as the human–robot belief)
    beta_is_scheduled: bool = True

    num_envs: int
    system: Any
    schedules: Any
    opponents: Any
    beta: np.ndarray
    steps: np.ndarray
    state_fields: Any

    def _open_adversary_channel(self) -> None:
        #: the disturbance (N, k) the adversary set, None where the opponent plays
        self.adversary_disturbances: np.ndarray | None = None
        #: β (N, p) the adversary holds, None where the schedule gives it
        self.adversary_betas: np.ndarray | None = None
        #: whether sub-envs step on past their episodes' ends
        self.episodes_held = False
        self._held_horizon: tuple[Any] | None = None

    def set_adversary_inputs(self, values: np.ndarray | None) -> None:
        """The disturbance (N, k) of the next steps in place of the opponent's; None: the opponent again."""
        if values is None:
            self.adversary_disturbances = None
            return
        system = self.system
        if not system.has_disturbance:
            raise ValueError(f"{system.name} has no disturbance: its adversary moves β (set_adversary_betas)")
        self.adversary_disturbances = _rows_of("set_adversary_inputs", values, (self.num_envs, system.disturbance_dim))

    def set_adversary_betas(self, values: np.ndarray | None) -> None:
        """β (N, p) from now on (the next decision and step read it) in place of the schedule's;
        None: the schedule again from the next step."""
        if values is None:
            self.adversary_betas = None
            return
        if not self.beta_is_scheduled:
            raise ValueError(f"{type(self).__name__} derives β from its state; it takes no β from an adversary")
        betas = _rows_of("set_adversary_betas", values, (self.num_envs, self.system.beta_dim))
        self.adversary_betas = betas
        self.beta[:] = betas

    def hold_safety_horizon(self, horizon: float | None, held: bool = True) -> None:
        """The time-to-go a filter queries V at (None: the model's horizon) until ``held=False``
        returns it to the env's own (a countdown to its deadline, or the model's)."""
        self._held_horizon = (None if horizon is None else float(horizon),) if held else None

    def held_safety_horizon(self, own: Any) -> Any:
        """The held time-to-go where one is held, else ``own`` (the env's)."""
        return own if self._held_horizon is None else self._held_horizon[0]

    def hold_episodes(self, held: bool = True) -> None:
        """Let the sub-envs step on past their episodes' ends: they still report ``terminated`` and
        ``truncated``, but are never reset for it (a closed loop run for a fixed number of steps)."""
        self.episodes_held = bool(held)

    def _system_state_array(self) -> np.ndarray:
        if self.system_state_field is None:
            raise NotImplementedError(f"{type(self).__name__} integrates no state of its system {self.system.name}")
        return getattr(self, self.system_state_field)

    def system_states(self) -> np.ndarray:
        """The system's states (N, n), the ones its dynamics integrate (a copy)."""
        return self._system_state_array().copy()

    def reset_alike(self, seed: int = 0) -> None:
        """Reset every sub-env to sub-env 0's reset (with ``seed``) at the cost of one reset, for a
        caller that then places each sub-env's start itself (:meth:`place`); sub-env i still gets a
        generator of its own, seeded ``seed + i`` as ``reset(seed=seed)`` would seed it."""
        observation, _ = self._reset_env(0, int(seed), None)
        for name in (*self.state_fields, "steps"):
            rows = getattr(self, name)
            rows[1:] = rows[0]
        for env in range(1, self.num_envs):
            self._generators[env], self._generator_seeds[env] = seeding.np_random(int(seed) + env)
            self.schedules.capture(env)
            capture_opponent = getattr(self.opponents, "capture", None)
            if capture_opponent is not None:
                capture_opponent(env)
        self._observations = np.tile(observation, (self.num_envs,) + (1,) * np.ndim(observation))
        self._autoreset_envs[:] = False
        self._has_reset = True

    def place(self, states: np.ndarray, betas: np.ndarray | None = None) -> None:
        """Put every sub-env at the system's states (N, n) (wrapped) and β (N, p) at step 0;
        the rest of each episode's state stays as its last reset left it."""
        system = self.system
        states = _rows_of("place", states, (self.num_envs, system.state_dim))
        self._system_state_array()[:] = system.wrap_state(states)
        if betas is not None:
            self.beta[:] = _rows_of("place's betas", betas, (self.num_envs, system.beta_dim))
        self.steps[:] = 0

    def opponent_moves(self, rows: np.ndarray) -> np.ndarray:
        """The raw disturbances (M, k) of the sub-envs ``rows``: the adversary's, else the opponent's."""
        if self.adversary_disturbances is not None:
            return self.adversary_disturbances[rows]
        return self.opponents(self, rows)

    def next_betas(self, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """β (M, p) of the sub-envs ``rows`` after a step to ``steps``: the adversary's, else the schedule's."""
        if self.adversary_betas is not None:
            return self.adversary_betas[rows]
        return self.schedules(rows, steps)
