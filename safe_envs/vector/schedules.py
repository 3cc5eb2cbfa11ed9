"""β(t) of N episodes at once, each drawn by the single env's schedule.

The vector env resets each sub-env with the single env's own code, which draws the episode's
schedule (:meth:`BetaSchedule.reset`) from that sub-env's generator. :meth:`ScheduleBatch.capture`
then copies what was drawn into row i, and :meth:`ScheduleBatch.__call__` evaluates all rows with
array operations that repeat the schedule's own, in the same order (so the values are the same
bits):

- constant (``ConstantSchedule``): the value;
- random jumps (``PiecewiseConstantSchedule``): the jump times, padded with +∞, and the values;
- random drift (``SmoothDriftSchedule``): the sinusoids' centre, amplitudes, frequencies, phases;
- ``"random"`` (``RandomKindSchedule``): the kind drawn for the episode, stored as that kind;
- a named function of t (``FunctionSchedule``): a table over the episode's steps, filled once;
- any other schedule: a copy per sub-env, evaluated one by one (correct, not fast).

So a schedule object given to the vector env serves each sub-env as that sub-env's own copy.
"""

from __future__ import annotations

import copy

import numpy as np

from safe_envs.schedules import (
    BetaSchedule,
    ConstantSchedule,
    FunctionSchedule,
    PiecewiseConstantSchedule,
    RandomKindSchedule,
    SmoothDriftSchedule,
)

CONSTANT, JUMPS, DRIFT, TABLE, OPAQUE = range(5)
#: numpy sums fewer than 8 terms in order; more go pairwise along a contiguous axis, so a drift with
#: 8 or more sinusoids is evaluated per sub-env
_ORDERED_SUM_TERMS = 8


class ScheduleBatch:
    """The β schedules of ``num_envs`` episodes, captured from one single-env schedule."""

    def __init__(self, schedule: BetaSchedule, num_envs: int, dt: float, max_steps: int):
        self.schedule = schedule
        self.dt = float(dt)
        self.max_steps = int(max_steps)
        size = len(schedule.low)
        self.kind = np.full(num_envs, CONSTANT, dtype=np.int8)
        self.constant = np.zeros((num_envs, size))
        self.jump_times = np.full((num_envs, 0), np.inf)
        self.jump_values = np.zeros((num_envs, 1, size))
        self.drift: dict[str, np.ndarray] = {}
        self.table: np.ndarray | None = None
        self.opaque: dict[int, BetaSchedule] = {}

    def capture(self, env: int) -> None:
        """Store the episode the schedule has just drawn (in its ``reset``) as sub-env ``env``'s."""
        active = self.schedule.active if type(self.schedule) is RandomKindSchedule else self.schedule
        kind = type(active)
        self.opaque.pop(env, None)
        if kind is ConstantSchedule:
            self.kind[env] = CONSTANT
            self.constant[env] = active.value
        elif kind is PiecewiseConstantSchedule:
            self.kind[env] = JUMPS
            self._store_jumps(env, active.times, active.values)
        elif kind is SmoothDriftSchedule and active.components < _ORDERED_SUM_TERMS:
            self.kind[env] = DRIFT
            self._store_drift(env, active)
        elif kind is FunctionSchedule:
            self.kind[env] = TABLE
            if self.table is None:  # a function of t alone: one table serves every episode
                self.table = np.stack([active(step * self.dt) for step in range(self.max_steps + 1)])
        else:
            self.kind[env] = OPAQUE
            self.opaque[env] = copy.deepcopy(self.schedule)

    def _store_jumps(self, env: int, times: np.ndarray, values: np.ndarray) -> None:
        count = len(times)
        if count > self.jump_times.shape[1]:  # widen the padded tables for this many jumps
            extra = count - self.jump_times.shape[1]
            self.jump_times = np.pad(self.jump_times, ((0, 0), (0, extra)), constant_values=np.inf)
            self.jump_values = np.pad(self.jump_values, ((0, 0), (0, extra), (0, 0)))
        self.jump_times[env] = np.inf
        self.jump_times[env, :count] = times
        self.jump_values[env, : count + 1] = values

    def _store_drift(self, env: int, schedule: SmoothDriftSchedule) -> None:
        parts = {
            "center": schedule.center,
            "amplitudes": schedule.amplitudes,
            "frequencies": schedule.frequencies,
            "phases": schedule.phases,
        }
        if not self.drift or self.drift["amplitudes"].shape[1:] != schedule.amplitudes.shape:
            self.drift = {name: np.zeros((len(self.kind),) + value.shape) for name, value in parts.items()}
        for name, value in parts.items():
            self.drift[name][env] = value

    def __call__(self, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """β of the sub-envs ``rows`` at their step counts ``steps`` (time steps · dt), shape (M, p)."""
        kinds = self.kind[rows]
        first = kinds[0] if len(kinds) else CONSTANT
        if np.all(kinds == first):
            return self._evaluate(first, rows, steps)
        values = np.empty((len(rows), self.constant.shape[1]))
        for kind in np.unique(kinds):
            chosen = kinds == kind
            values[chosen] = self._evaluate(kind, rows[chosen], steps[chosen])
        return values

    def _evaluate(self, kind: int, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
        times = steps * self.dt
        if kind == CONSTANT:
            return self.constant[rows]
        if kind == JUMPS:  # the schedule's searchsorted(times, t, side="right"): how many jumps are ≤ t
            passed = np.sum(self.jump_times[rows] <= times[:, None], axis=1)
            return self.jump_values[rows, passed]
        if kind == DRIFT:
            drift = {name: value[rows] for name, value in self.drift.items()}
            t = times[:, None, None]
            waves = drift["amplitudes"] * np.sin(2 * np.pi * drift["frequencies"] * t + drift["phases"])
            raw = drift["center"] + np.sum(waves, axis=1)
            return np.clip(raw, self.schedule.low, self.schedule.high)
        if kind == TABLE and np.all(steps <= self.max_steps):
            return self.table[steps]
        if kind == TABLE:
            return np.stack([self.schedule(t) for t in times])
        return np.stack([self.opaque[int(env)](t) for env, t in zip(rows, times, strict=True)])
