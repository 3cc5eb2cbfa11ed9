"""The falsifiers' search: the cross-entropy method (CEM) per start, and its settings.

Both falsifiers (:func:`filters.assurance.falsify.falsify` over the disturbance and β schedules of a
closed loop, :func:`filters.assurance.robot_falsify.falsify_robot` over the human's headings) search,
for each start of a batch, the candidate that minimises a score. A candidate is an array of one
shape per start (the values of ``segments`` pieces of the horizon) in a box [low, high]; the caller
simulates the candidates and scores them, this module chooses them:

- round one holds the caller's first candidates (``first_round``: random shooting's round, with
  whatever fixed candidates the problem suggests);
- each later round draws ``samples`` candidates per start from a diagonal Gaussian, clipped to the
  box, fitted to the elites: the ``elite_count`` lowest-scoring candidates among this round's and
  the elites kept from before (stable on ties), their standard deviation floored at ``min_std`` so
  that the search goes on exploring;
- the best candidate per start so far, its score, and the best score after each round are kept.

:class:`CrossEntropySearch` is asked for each round's candidates (:meth:`~CrossEntropySearch.ask`)
and told their scores (:meth:`~CrossEntropySearch.tell`), so the caller keeps its simulation's
records of the improving candidates. Each start draws from its own generator
(:meth:`SearchSettings.generators`, keyed by the seed and the start's index), in start order, so a
start's search is the same in any chunk of starts and on any backend.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from filters.assurance.arguments import positive_integer

__all__ = ["MIN_STD", "CrossEntropySearch", "RoundBest", "SearchSettings", "search_settings"]

#: the smallest standard deviation a refit keeps by default (unit coordinates)
MIN_STD = 0.05
#: the names the search's settings were once passed by, and their names now
RENAMED = {"iterations": "rounds"}


@dataclass(frozen=True)
class SearchSettings:
    """The settings of one CEM search (they travel to a backend's workers with the search)."""

    #: candidates per start and round
    samples: int = 16
    #: CEM rounds; the first is random shooting's
    rounds: int = 3
    #: equal pieces of the horizon a candidate is piecewise constant over
    segments: int = 8
    #: the share of a round's ``samples`` kept as elites (at least ``min_elites``)
    elite_fraction: float = 0.25
    #: the fewest elites a refit keeps
    min_elites: int = 1
    #: the floor of the refitted standard deviations
    min_std: float = MIN_STD
    #: the key of every random draw, with each start's index
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("samples", "rounds", "segments", "min_elites"):
            positive_integer(name, getattr(self, name))
        positive_integer("seed", self.seed, low=0)
        fraction = self.elite_fraction
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
            raise ValueError(f"elite_fraction must lie in (0, 1], got {fraction!r}")
        floor = self.min_std
        if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not (math.isfinite(floor) and floor >= 0):
            raise ValueError(f"min_std must be a finite number ≥ 0, got {floor!r}")

    @property
    def elite_count(self) -> int:
        """The elites a refit keeps: ⌈elite_fraction · samples⌉, at least ``min_elites``."""
        return max(self.min_elites, int(math.ceil(self.elite_fraction * self.samples)))

    def generators(self, indices: Sequence[int] | np.ndarray) -> list[np.random.Generator]:
        """One generator per start, keyed by (seed, 2, the start's index) alone."""
        return [np.random.default_rng([self.seed, 2, int(index)]) for index in indices]


def search_settings(
    settings: SearchSettings | None,
    keywords: dict[str, Any],
    caller: str,
    default: SearchSettings | None = None,
    stacklevel: int = 3,
) -> SearchSettings:
    """``settings`` (else ``default``, else :class:`SearchSettings`'s defaults) with the fields that
    ``keywords`` name replaced: the settings a function that also takes them one by one searches
    with. A former name (``iterations``: ``rounds``) is accepted with a DeprecationWarning; a name
    that is no setting is the TypeError Python raises for an unknown keyword of ``caller``.
    ``stacklevel``: the warning's, as :func:`warnings.warn` counts (3: the caller's caller)."""
    if settings is not None and not isinstance(settings, SearchSettings):
        raise TypeError(f"settings must be a SearchSettings, got {settings!r}")
    keywords = dict(keywords)
    for old, new in RENAMED.items():
        if old not in keywords:
            continue
        if new in keywords:
            raise TypeError(f"{caller}() got both {new}= and its former name {old}=: pass {new}= alone")
        warnings.warn(f"{caller}: {old}= is deprecated, pass {new}=", DeprecationWarning, stacklevel=stacklevel)
        keywords[new] = keywords.pop(old)
    names = {field.name for field in dataclasses.fields(SearchSettings)}
    unknown = sorted(set(keywords) - names)
    if unknown:
        raise TypeError(f"{caller}() got an unexpected keyword argument {unknown[0]!r}")
    base = settings if settings is not None else default if default is not None else SearchSettings()
    return dataclasses.replace(base, **keywords) if keywords else base


class RoundBest(NamedTuple):
    """Of one round, per start: the index of its lowest-scoring candidate, and whether that one
    improved on every earlier round's best (strictly lower)."""

    index: np.ndarray
    improved: np.ndarray


class CrossEntropySearch:
    """CEM for ``len(rngs)`` starts at once, over candidates in [``low``, ``high``] (see the module
    docstring): :meth:`ask` for a round's candidates (starts, samples, *shape), :meth:`tell` their scores.

    ``first_round(rngs)`` gives round one's candidates, drawn from the starts' generators in start
    order. ``best_score`` (starts,), ``best_candidate`` (starts, *shape) and ``best_by_round``
    (rounds, starts) hold what was found so far."""

    def __init__(
        self,
        settings: SearchSettings,
        rngs: list[np.random.Generator],
        first_round: Callable[[list[np.random.Generator]], np.ndarray],
        low: float,
        high: float,
    ):
        self.settings, self.rngs, self.first_round = settings, rngs, first_round
        self.low, self.high = low, high
        self.round = 0
        self.elites: np.ndarray | None = None
        self.elite_scores = np.zeros((len(rngs), 0))
        self.best_score = np.full(len(rngs), np.inf)
        self.best_candidate: np.ndarray | None = None
        self.best_by_round = np.empty((settings.rounds, len(rngs)))

    def ask(self) -> np.ndarray:
        """This round's candidates (starts, samples, *shape): the first round's, then the refitted
        Gaussians' samples clipped to the box."""
        if self.round >= self.settings.rounds:
            raise RuntimeError(f"the search has run its {self.settings.rounds} rounds")
        if self.round == 0:
            return self.first_round(self.rngs)
        mean = self.elites.mean(axis=1)
        std = np.maximum(self.elites.std(axis=1), self.settings.min_std)
        noise = np.stack([rng.standard_normal((self.settings.samples, *mean.shape[1:])) for rng in self.rngs])
        return np.clip(mean[:, None] + std[:, None] * noise, self.low, self.high)

    def tell(self, candidates: np.ndarray, scores: np.ndarray) -> RoundBest:
        """Take this round's ``candidates`` (starts, samples, *shape: as played, which may differ
        from what :meth:`ask` gave) and their ``scores`` (starts, samples; lower is better): keep
        the best, refit the elites, and say which candidate of each start was best."""
        rows = np.arange(len(scores))
        index = np.argmin(scores, axis=1)
        round_best = scores[rows, index]
        improved = round_best < self.best_score
        self.best_score = np.where(improved, round_best, self.best_score)
        if self.best_candidate is None:
            self.best_candidate = np.zeros((len(scores), *candidates.shape[2:]))
        self.best_candidate[improved] = candidates[rows, index][improved]
        self.best_by_round[self.round] = self.best_score
        self._refit(candidates, scores)
        self.round += 1
        return RoundBest(index, improved)

    def _refit(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        """The elites: the lowest-scoring of the elites kept and this round's candidates (stable on ties)."""
        pool = candidates if self.elites is None else np.concatenate([self.elites, candidates], axis=1)
        pool_scores = np.concatenate([self.elite_scores, scores], axis=1)
        order = np.argsort(pool_scores, axis=1, kind="stable")[:, : self.settings.elite_count]
        self.elites = np.take_along_axis(pool, order.reshape(order.shape + (1,) * (pool.ndim - 2)), axis=1)
        self.elite_scores = np.take_along_axis(pool_scores, order, axis=1)
