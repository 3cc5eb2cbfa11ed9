"""Air3D's β over time: the paper's engine failure, and turn-rate drops that leave the evader recoverable.

A drop in β (the evader's turn-rate bound 4 + β) grows the tube. Mid-episode it can put a state
that was safe at the old β inside the tube at the new one, where no filter can help. With
``recoverable_drops=True`` (``ParamAir3D-v1``) the env holds a scheduled drop until the pursuer is
far enough away: β falls only as far as :data:`TUBE_RADII` admits at the pursuer's distance,
so the state after every drop lies outside the tube at the new β. Rises shrink the tube and pass.

The rule uses the env's own geometry only (a distance and a table); the env imports no filter or
model. The table's radii come from hj_reachability, not from the network:
``python benchmarks/air3d_tube_radii.py`` solves them, and ``tests/test_air3d_recoverable_drops.py``
checks the table against a coarse solve.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TUBE_RADII", "engine_failure", "lowest_admitted_beta", "recoverable_beta"]

#: (β, r): every state whose pursuer lies more than r (m) from the evader is outside the 1 s tube at
#: that β; smaller β, larger tube. From hj_reachability on two grids (spacing 0.05 and 0.025 m):
#: beyond r every grid point has V > 0.075, more than V changes across half a cell, so V > 0 there
#: (``benchmarks/air3d_tube_radii.py`` derives r and prints the bounds).
TUBE_RADII: tuple[tuple[float, float], ...] = (
    (-1.5, 1.12),
    (-1.0, 1.00),
    (-0.5, 0.90),
    (0.0, 0.85),
    (0.5, 0.77),
    (1.0, 0.75),
    (1.5, 0.70),
)
_TABLE_BETAS, _TABLE_RADII = (np.array(column) for column in zip(*TUBE_RADII, strict=True))


def engine_failure(t: float, t0: float = 0.0025, t1: float = 0.25) -> np.ndarray:
    """The paper's demo: nominal β = 1.0 (bound 5 rad/s), −1.5 (bound 2.5 rad/s) on [t0, t1).

    The comparisons allow 1e-9 s so that times computed as k·dt land on the intended side.
    """
    failed = (t0 - 1e-9) <= t < (t1 - 1e-9)
    return np.array([-1.5 if failed else 1.0])


def lowest_admitted_beta(distance: float | np.ndarray) -> np.ndarray:
    """The smallest table β whose tube lies wholly within ``distance`` of the evader, (…,) array.

    ``+inf`` where even the largest β's radius exceeds the distance: no drop is admitted there.
    Between table points the tube of the lower one bounds it, so only table points are admitted.
    """
    admitted = np.asarray(distance, dtype=np.float64)[..., None] >= _TABLE_RADII
    return np.where(admitted, _TABLE_BETAS, np.inf).min(axis=-1)


def recoverable_beta(current: np.ndarray, scheduled: np.ndarray, distance: float | np.ndarray) -> np.ndarray:
    """β after a step: the schedule's, except that a drop falls no lower than the distance admits.

    ``current`` and ``scheduled`` are (…, 1) arrays of β, ``distance`` the pursuer's distance after
    the step (…,). A held drop keeps the current β; it is released once the pursuer is far enough.
    """
    current, scheduled = np.asarray(current, dtype=np.float64), np.asarray(scheduled, dtype=np.float64)
    drops = scheduled < current
    if not np.any(drops):  # no drop this step: nothing to hold
        return scheduled
    floor = lowest_admitted_beta(distance)[..., None]
    held = np.maximum(scheduled, np.minimum(current, floor))
    return np.where(drops, held, scheduled)
