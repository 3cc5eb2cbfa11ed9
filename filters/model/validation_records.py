"""The measured records of a model's ``validation`` section that the filter reads for its warnings.

:func:`grid_error` is the model's error against a grid solver (``validation.grid``, written by
the grid-agreement benchmarks); :class:`TubeGrowth` is how much the tube {V ≤ 0} still grows at
the end of the horizon (``validation.tube_convergence``, written by
benchmarks/tube_convergence.py). Either reads as None where the model records none.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def grid_error(metadata: dict[str, Any]) -> float | None:
    """The model's measured error in V's units, where one is recorded: the largest RMS difference
    between its V and a grid solver's over the compared box, among the rows of ``validation.grid``
    (the grid-agreement benchmarks write them); None where no row records one."""
    grid = (metadata.get("validation") or {}).get("grid") or {}
    errors = [row.get("mse") for row in grid.get("rows", ()) if isinstance(row, dict)]
    errors = [float(e) for e in errors if isinstance(e, (int, float)) and math.isfinite(e) and e >= 0]
    return math.sqrt(max(errors)) if errors else None


@dataclasses.dataclass(frozen=True)
class TubeGrowth:
    """How much the tube {V ≤ 0} still changes in the last ``delta_s`` of the model's horizon, on
    ``samples`` uniform samples of the state box and β (benchmarks/tube_convergence.py, stored as
    ``validation.tube_convergence``).

    ``joined``: the share of the box inside the tube at T but not at T − ΔT; ``left``: inside at
    T − ΔT but not at T. The true tube only grows with τ, so ``left`` is the learned V's noise at
    the tube's edge, and the tube still grows where ``joined`` exceeds it by more than three
    standard errors of the difference (≈ sqrt((joined + left) / samples)).
    """

    delta_s: float
    samples: int
    joined: float
    left: float

    RECORD = "tube_convergence"

    @property
    def net_per_s(self) -> float:
        """The net share of the box that joins the tube per second at T."""
        return (self.joined - self.left) / self.delta_s

    @property
    def stderr_per_s(self) -> float:
        """The standard error of :attr:`net_per_s` from the sampling."""
        return math.sqrt((self.joined + self.left) / self.samples) / self.delta_s

    @property
    def still_grows(self) -> bool:
        """Whether the tube measurably grows at T (net growth beyond three standard errors)."""
        return self.net_per_s > 3.0 * self.stderr_per_s

    def record(self, how: str) -> dict[str, Any]:
        """The ``validation.tube_convergence`` entry, with ``how`` it was measured."""
        return {
            "delta_s": self.delta_s,
            "samples": self.samples,
            "joined_fraction": self.joined,
            "left_fraction": self.left,
            "net_growth_per_s": self.net_per_s,
            "growth_stderr_per_s": self.stderr_per_s,
            "how": how,
        }

    @classmethod
    def recorded(cls, metadata: dict[str, Any]) -> TubeGrowth | None:
        """The measurement the model's JSON records, or None where it records none (or a malformed one)."""
        record = (metadata.get("validation") or {}).get(cls.RECORD)
        if not isinstance(record, dict):
            return None
        try:
            growth = cls(
                float(record["delta_s"]),
                int(record["samples"]),
                float(record["joined_fraction"]),
                float(record["left_fraction"]),
            )
        except (KeyError, TypeError, ValueError):
            return None
        values = (growth.delta_s, growth.joined, growth.left)
        if not (all(map(math.isfinite, values)) and growth.delta_s > 0 and growth.samples > 0):
            return None
        return growth
