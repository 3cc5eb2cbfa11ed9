"""The filter's CBF smoothing: the policy's control projected onto ṁ ≥ −α (m − threshold).

With ``smoothing="cbf"`` the decision treats V as a control barrier function: the closest control
to the policy's whose margin rate under the worst disturbance d*(∇V) is at least −α (m − threshold),
a one-constraint QP with a closed-form solution, saturated into the control set and the action box.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def cbf_projection(
    system: Any,
    sign: float,
    rate: float,
    threshold: float,
    at: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    policy: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Closest controls to the policy's (float32, the policy's shape) with ṁ ≥ −``rate`` (m − threshold)
    under the worst disturbance; ``at``: states, β, ∇V and margins of the rows; ``box``: the
    action space's (low, high)."""
    states, params, gradient, margin = at
    drift = system.drift(states, params)
    if system.has_disturbance:
        disturbance = system.optimal_disturbance(states, gradient, params)
        drift = drift + np.einsum("nik,nk->ni", system.disturbance_matrix(states, params), disturbance)
    direction = sign * np.asarray(system.control_effect(states, gradient, params))
    offset = sign * np.sum(gradient * drift, axis=1)
    required = -rate * (margin - threshold) - offset
    controls = policy.astype(np.float64).reshape(len(states), system.control_dim)
    shortfall = required - np.sum(direction * controls, axis=1)
    norm = np.sum(direction**2, axis=1)
    step = np.where((shortfall > 0) & (norm > 0), shortfall / np.where(norm > 0, norm, 1.0), 0.0)
    controls = system.control_set.project(controls + step[:, None] * direction, states, params)
    return np.clip(controls.reshape(policy.shape), box[0], box[1]).astype(np.float32)
