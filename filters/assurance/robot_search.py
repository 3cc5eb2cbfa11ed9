"""One search of the robot falsifier: its settings (:class:`RobotSearch`) and its findings
(:class:`RobotFalsification`).

The settings travel to the backend's workers, so they are a frozen dataclass that checks itself:
the filter's mode (``"adaptive"``, ``"nominal"``, or ``"none"``: the unfiltered robot), the episode,
the start set (:mod:`filters.assurance.robot_starts`), the human's strategy
(:mod:`filters.assurance.robot_strategies`) and the CEM's budget. The findings are per start: the
worst clearance found, the worst candidate, how that episode ended, and whether the filter called
the start safe. Only starts called safe count as violations: a filter that says at the start
that it has no safe option has not broken its promise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from filters.assurance.robot_starts import START_SETS, NearStarts, StartDistribution
from filters.assurance.robot_strategies import DEFAULT_LEAD, STRATEGIES
from filters.assurance.search import SearchSettings

__all__ = ["MIN_ELITES", "MIN_STD", "MODES", "RobotFalsification", "RobotSearch"]

#: the filter modes the search runs under ("none": the unfiltered robot)
MODES = ("adaptive", "nominal", "none")
#: the smallest standard deviation of s a CEM refit keeps, so the search goes on exploring
MIN_STD = 0.1
#: the fewest elites a CEM refit keeps
MIN_ELITES = 2


@dataclass(frozen=True)
class RobotSearch:
    """The settings of one search (they travel to the backend's workers): the episode (``mode``,
    ``max_time``, ``dt``, ``starts``), the CEM's :attr:`settings`, a
    :class:`~filters.assurance.search.SearchSettings` of ``segments``, ``samples``, ``rounds``,
    ``elite_fraction`` and ``seed`` (with the robot's floors: at least 2 elites, σ ≥ 0.1), the
    human's ``strategy`` (``"open_loop"`` or ``"pursuit"``, with its ``lead`` in seconds) and the
    filter's ``opponent_steps`` (None: the filter's default)."""

    mode: str = "adaptive"
    segments: int = 8
    samples: int = 12
    rounds: int = 3
    elite_fraction: float = 0.25
    seed: int = 0
    max_time: float = 8.0
    dt: float = 0.05
    starts: StartDistribution | NearStarts = field(default_factory=StartDistribution)
    strategy: str = "open_loop"
    lead: float = DEFAULT_LEAD
    opponent_steps: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if not isinstance(self.starts, tuple(START_SETS.values())):
            raise ValueError(f"starts must be one of the start sets {tuple(START_SETS)}, got {self.starts!r}")
        lead = self.lead
        if isinstance(lead, bool) or not isinstance(lead, (int, float)) or not 0 <= lead < float("inf"):
            raise ValueError(f"lead must be a finite number of seconds >= 0, got {lead!r}")
        steps = self.opponent_steps
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0):
            raise ValueError(f"opponent_steps must be None or an integer >= 0, got {steps!r}")
        if steps is not None and self.mode == "none":
            raise ValueError("opponent_steps sets the filter's look-ahead: the unfiltered robot (mode 'none') has none")
        _ = self.settings  # building the search's settings checks them, each error naming its field
        if self.samples < 4:
            raise ValueError(f"samples must be at least 4 (round one holds s = +1, −1, 0 and more), got {self.samples}")

    @property
    def settings(self) -> SearchSettings:
        """The CEM's settings."""
        return SearchSettings(
            samples=self.samples,
            rounds=self.rounds,
            segments=self.segments,
            elite_fraction=self.elite_fraction,
            min_elites=MIN_ELITES,
            min_std=MIN_STD,
            seed=self.seed,
        )

    @property
    def steps(self) -> int:
        """The episode's steps."""
        return int(round(self.max_time / self.dt))

    @property
    def elite_count(self) -> int:
        """The elites of each CEM refit."""
        return self.settings.elite_count

    @property
    def filter_options(self) -> dict[str, Any]:
        """The filter's settings (``SafetyFilterVectorWrapper``'s keywords) under modes other than "none"."""
        options: dict[str, Any] = {"mode": self.mode}
        if self.opponent_steps is not None:
            options["opponent_steps"] = int(self.opponent_steps)
        return options

    def adversary(self) -> str:
        """The adversary in words, as the certificate records it."""
        budget = f"{self.segments} segments x {self.samples} samples x {self.rounds} rounds"
        if self.strategy == "pursuit":
            return (
                "falsifier: CEM over a closed-loop pursuit in the human's admitted headings: each step "
                f"s = clip(offset of the heading towards the robot {self.lead:g} s ahead from the goal direction "
                "/ w(b) + θ, −1, 1) of the arc at the current belief (θ = 0: pursuit inside the arc, an edge step "
                "that lowers the belief while the robot lies outside it; |θ| = 1: the arc's edge), "
                f"θ ∈ [−1,1] per segment, {budget}"
            )
        return (
            f"falsifier: CEM over the human's admitted headings (s ∈ [−1,1] of the arc at the current belief), {budget}"
        )


@dataclass
class RobotFalsification:
    """The worst case found per start (N,), in start order."""

    indices: np.ndarray
    min_clearance: np.ndarray
    #: the worst sequence of s found per start (N, segments)
    worst_inputs: np.ndarray
    #: whether the worst episode ended on the robot's goal, or with the robot out of the workspace
    goal_reached: np.ndarray
    out_of_bounds: np.ndarray
    #: the lowest clearance after each round (rounds, N): CEM's progress
    worst_by_round: np.ndarray
    seconds: float = 0.0
    #: whether the filter called the start safe: its first decision had a safe option
    #: (``info["no_safe_action"]`` False at the first step, in some row of the start); None: every start
    called_safe: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.called_safe is None:
            self.called_safe = np.ones(len(self.indices), dtype=bool)

    @property
    def collided(self) -> np.ndarray:
        """Whether the worst episode collides: clearance ≤ 0 (‖robot − human‖ ≤ the 0.3 m radius)."""
        return self.min_clearance <= 0.0

    @property
    def violations(self) -> int:
        """The collisions from starts the filter called safe."""
        return int(np.sum(self.collided & self.called_safe))

    @property
    def called_unsafe(self) -> int:
        """The starts the filter called unsafe (no safe option at its first decision)."""
        return int(np.sum(~self.called_safe))

    @property
    def unsafe_start_collisions(self) -> int:
        """The collisions from starts the filter called unsafe (no violation: the filter said so)."""
        return int(np.sum(self.collided & ~self.called_safe))

    @classmethod
    def joined(cls, parts: list[RobotFalsification], seconds: float) -> RobotFalsification:
        """The chunks' findings, in chunk order, as one."""
        by_start = ("indices", "min_clearance", "worst_inputs", "goal_reached", "out_of_bounds", "called_safe")
        fields = {name: np.concatenate([getattr(part, name) for part in parts]) for name in by_start}
        worst_by_round = np.concatenate([part.worst_by_round for part in parts], axis=1)
        return cls(**fields, worst_by_round=worst_by_round, seconds=seconds)
