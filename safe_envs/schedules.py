"""Time-varying parameter schedules β(t) for the environments.

A schedule is sampled once per episode from the environment's ``np_random`` and then
evaluated at the simulation time. Every schedule stays inside the system's parameter bounds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class BetaSchedule:
    """β(t) for one episode; subclasses draw their randomness in :meth:`reset`."""

    def __init__(self, low: np.ndarray, high: np.ndarray, nominal: np.ndarray):
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.nominal = np.asarray(nominal, dtype=np.float64)

    def reset(self, rng: np.random.Generator, duration: float) -> None:
        """Draw this episode's schedule."""

    def __call__(self, t: float) -> np.ndarray:
        raise NotImplementedError


class ConstantSchedule(BetaSchedule):
    """β fixed at the nominal value (or a value drawn uniformly per episode with ``randomize``)."""

    def __init__(self, low, high, nominal, randomize: bool = False):
        super().__init__(low, high, nominal)
        self.randomize = randomize
        self.value = self.nominal.copy()

    def reset(self, rng: np.random.Generator, duration: float) -> None:
        self.value = rng.uniform(self.low, self.high) if self.randomize else self.nominal.copy()

    def __call__(self, t: float) -> np.ndarray:
        return self.value.copy()


class PiecewiseConstantSchedule(BetaSchedule):
    """Random jumps: β starts at the nominal value and jumps to uniform values at Poisson times."""

    def __init__(self, low, high, nominal, mean_jumps: float = 2.0):
        super().__init__(low, high, nominal)
        self.mean_jumps = mean_jumps
        self.times = np.zeros(0)
        self.values = self.nominal[None].copy()

    def reset(self, rng: np.random.Generator, duration: float) -> None:
        count = rng.poisson(self.mean_jumps)
        self.times = np.sort(rng.uniform(0.0, duration, count))
        self.values = np.concatenate([self.nominal[None], rng.uniform(self.low, self.high, (count, len(self.low)))])

    def __call__(self, t: float) -> np.ndarray:
        return self.values[np.searchsorted(self.times, t, side="right")].copy()


class SmoothDriftSchedule(BetaSchedule):
    """Smooth random drift: a sum of a few random sinusoids around a random centre, clipped to the bounds."""

    def __init__(self, low, high, nominal, components: int = 3):
        super().__init__(low, high, nominal)
        self.components = components
        self.center = self.nominal.copy()
        self.amplitudes = np.zeros((components, len(self.low)))
        self.frequencies = np.ones((components, len(self.low)))
        self.phases = np.zeros((components, len(self.low)))

    def reset(self, rng: np.random.Generator, duration: float) -> None:
        shape = (self.components, len(self.low))
        half_range = (self.high - self.low) / 2
        self.center = rng.uniform(self.low, self.high)
        self.amplitudes = rng.uniform(0.0, 1.0, shape) * half_range / self.components
        self.frequencies = rng.uniform(0.25, 2.0, shape) / max(duration, 1e-9)
        self.phases = rng.uniform(0.0, 2 * np.pi, shape)
        self.start = self._raw(0.0)

    def _raw(self, t: float) -> np.ndarray:
        return self.center + np.sum(self.amplitudes * np.sin(2 * np.pi * self.frequencies * t + self.phases), axis=0)

    def __call__(self, t: float) -> np.ndarray:
        return np.clip(self._raw(t), self.low, self.high)


class FunctionSchedule(BetaSchedule):
    """A fixed, deterministic β(t) (e.g. a paper's demo), clipped to the bounds."""

    def __init__(self, low, high, nominal, function: Callable[[float], np.ndarray]):
        super().__init__(low, high, nominal)
        self.function = function

    def __call__(self, t: float) -> np.ndarray:
        return np.clip(np.asarray(self.function(t), dtype=np.float64).reshape(self.low.shape), self.low, self.high)


def make_schedule(
    name: str | BetaSchedule,
    low: np.ndarray,
    high: np.ndarray,
    nominal: np.ndarray,
    named: dict[str, Callable[[float], np.ndarray]] | None = None,
) -> BetaSchedule:
    """Build a schedule from its name: ``constant``, ``random_constant``, ``random_jumps``,
    ``random_drift``, ``random`` (one of the random kinds per episode) or an env-specific name
    in ``named`` (a demo)."""
    if isinstance(name, BetaSchedule):
        return name
    named = named or {}
    if name in named:
        return FunctionSchedule(low, high, nominal, named[name])
    builders = {
        "constant": lambda: ConstantSchedule(low, high, nominal),
        "random_constant": lambda: ConstantSchedule(low, high, nominal, randomize=True),
        "random_jumps": lambda: PiecewiseConstantSchedule(low, high, nominal),
        "random_drift": lambda: SmoothDriftSchedule(low, high, nominal),
        "random": lambda: RandomKindSchedule(low, high, nominal),
    }
    if name not in builders:
        raise ValueError(f"unknown beta_schedule {name!r}; expected one of {sorted(builders) + sorted(named)}")
    return builders[name]()


class RandomKindSchedule(BetaSchedule):
    """Each episode picks one of: random constant, random jumps, random drift."""

    def __init__(self, low, high, nominal):
        super().__init__(low, high, nominal)
        self.kinds = [
            ConstantSchedule(low, high, nominal, randomize=True),
            PiecewiseConstantSchedule(low, high, nominal),
            SmoothDriftSchedule(low, high, nominal),
        ]
        self.active: BetaSchedule = self.kinds[0]

    def reset(self, rng: np.random.Generator, duration: float) -> None:
        self.active = self.kinds[int(rng.integers(len(self.kinds)))]
        self.active.reset(rng, duration)

    def __call__(self, t: float) -> np.ndarray:
        return self.active(t)
