"""The fixed settings of one falsifier search (:func:`filters.assurance.falsify.falsify`): what
the attacker minimises, the unit coordinates it searches in, the segments of the horizon, and how
many starts a chunk holds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters.assurance.input_sets import UnitMap
from filters.assurance.search import SearchSettings
from filters.assurance.simulator import segment_of_step
from safe_envs.systems.base import ControlAffineSystem

__all__ = ["RECORD_LIMIT", "SearchPlan", "check_search_settings", "plan_search", "starts_per_chunk"]

#: the most float64 numbers the per-step records of one chunk hold (64 MB): chunks shrink for long horizons
RECORD_LIMIT = 8_000_000


@dataclass(frozen=True)
class SearchPlan:
    """The fixed settings of one search, derived from :func:`~filters.assurance.falsify.falsify`'s arguments."""

    #: +1 for avoid problems, −1 for reach: the attacker minimises sign · outcome
    sign: float
    #: unit coordinates of the disturbance set; None for a system without disturbance
    disturbance_map: UnitMap | None
    vary_beta: bool
    #: the search's settings (one round for random shooting)
    settings: SearchSettings
    #: whether each start's first candidate of round one plays the model's d*
    use_model: bool
    #: step → segment index (steps + 1,)
    step_segment: np.ndarray
    beta_low: np.ndarray
    param_span: np.ndarray

    @property
    def disturbance_dim(self) -> int:
        return 0 if self.disturbance_map is None else self.disturbance_map.dim

    @property
    def dims(self) -> int:
        """Unit coordinates per segment: the disturbance's, then β's where it varies."""
        return self.disturbance_dim + (len(self.beta_low) if self.vary_beta else 0)

    @property
    def reserved(self) -> int:
        """Round one's rows per start kept for the model's d*."""
        return 1 if self.use_model else 0


def plan_search(
    system: ControlAffineSystem, settings: SearchSettings, steps: int, vary_beta: bool, model_adversary: bool
) -> SearchPlan:
    """The fixed settings of one search of ``system`` over ``steps`` steps."""
    return SearchPlan(
        sign=1.0 if system.problem == "avoid" else -1.0,
        disturbance_map=UnitMap(system.disturbance_set, "disturbance") if system.has_disturbance else None,
        vary_beta=vary_beta,
        settings=settings,
        use_model=bool(model_adversary) and system.has_disturbance,
        step_segment=segment_of_step(settings.segments, steps),
        beta_low=system.beta_low,
        param_span=system.beta_high - system.beta_low,
    )


def check_search_settings(
    system: ControlAffineSystem,
    steps: int,
    segments: int,
    vary_beta: bool,
    certified_moves_only: bool,
) -> None:
    if segments > steps:
        raise ValueError(f"segments ({segments}) must not exceed the number of steps ({steps})")
    if certified_moves_only and not vary_beta:
        raise ValueError("certified_moves_only restricts β schedules: it needs vary_beta=True")
    if not system.has_disturbance and not vary_beta:
        raise ValueError(f"{system.name} has no disturbance: the adversary needs vary_beta=True (a β schedule)")


def starts_per_chunk(system: ControlAffineSystem, plan: SearchPlan, steps: int, chunk_rows: int) -> int:
    """Starts per chunk: at most ``chunk_rows`` rollouts, and few enough that the per-step records stay
    within RECORD_LIMIT."""
    recorded = steps * (plan.dims + system.state_dim + system.control_dim)
    return max(1, min(chunk_rows, RECORD_LIMIT // max(1, recorded)) // plan.settings.samples)
