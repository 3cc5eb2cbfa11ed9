"""Air3D's own pieces of the sound bounds: the target function l, the filter's candidate controls
and the box of every Euler successor, as intervals over boxes of (x, β).

:class:`filters.model.bounds.IntervalNetwork` reads them from the registries at the end
(:data:`TARGET_INTERVALS`, :data:`TARGET_LINEAR`, :data:`SUCCESSOR_BOXES`, :data:`CANDIDATE_CONTROLS`),
by scenario name: another scenario adds its own functions there. Imports numpy, the standard
library and :mod:`filters.model.interval_arithmetic` only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from filters.model.interval_arithmetic import down, interval_cos, interval_multiply, interval_sin, interval_square, up

__all__ = [
    "CANDIDATE_CONTROLS",
    "CANDIDATE_SIGNS",
    "SUCCESSORS_BEYOND",
    "SUCCESSOR_BOXES",
    "TARGET_INTERVALS",
    "TARGET_LINEAR",
    "air3d_candidate_controls",
    "air3d_successor_box",
    "air3d_successors_beyond",
    "air3d_target_interval",
    "air3d_target_linear",
]


def air3d_target_interval(
    system, state_low: np.ndarray, state_high: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """l = √(x1² + x2² + 10⁻¹²) − R over a box of states (N, 3): its interval, and the interval
    of ∇l (N, 3) (x_i / √(…) for i = 1, 2; 0 for x3)."""
    s1, s2 = interval_square(state_low[:, 0], state_high[:, 0]), interval_square(state_low[:, 1], state_high[:, 1])
    inner_low, inner_high = down(down(s1[0] + s2[0]) + 1e-12), up(up(s1[1] + s2[1]) + 1e-12)
    root_low, root_high = down(np.sqrt(inner_low)), up(np.sqrt(inner_high))
    radius = float(system.collision_radius)
    target = down(root_low - radius), up(root_high - radius)
    gradient_low, gradient_high = np.zeros_like(state_low), np.zeros_like(state_high)
    for i in (0, 1):
        # x_i / ρ with ρ ∈ [root_low, root_high] > 0: the quotient's extremes are at the corners
        quotients = np.stack(
            [state_low[:, i] / root_low, state_low[:, i] / root_high, state_high[:, i] / root_low]
            + [state_high[:, i] / root_high]
        )
        gradient_low[:, i], gradient_high[:, i] = down(quotients.min(axis=0)), up(quotients.max(axis=0))
    # |x_i / ρ| ≤ 1 always (ρ ≥ |x_i|): clip, which only tightens a sound enclosure
    return target[0], target[1], (np.maximum(gradient_low, -1.0), np.minimum(gradient_high, 1.0))


def air3d_target_linear(
    system, state_low: np.ndarray, state_high: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(g (N, 3), c_low, c_high) with g · x + c_low ≤ l(x) ≤ g · x + c_high on each box of states.

    l = √(x1² + x2² + 10⁻¹²) − R is convex, so with g = ∇l at the box's centre m the tangent plane
    l(m) + g · (x − m) lies below l, and l − g · x, convex too, takes its maximum over the box at
    one of the four (x1, x2) corners. The slack 10⁻¹³ covers the rounding of l(m), of g (which
    need not be the exact gradient: |ĝ − ∇l| |x − m| ≤ 10⁻¹⁵ here) and of the corners' values.
    """
    centre = 0.5 * (state_low + state_high)
    root = np.sqrt(centre[:, 0] ** 2 + centre[:, 1] ** 2 + 1e-12)
    slope = np.zeros_like(centre)
    slope[:, 0], slope[:, 1] = centre[:, 0] / root, centre[:, 1] / root
    radius = float(system.collision_radius)
    lower = (root - radius) - slope[:, 0] * centre[:, 0] - slope[:, 1] * centre[:, 1]
    corners = []
    for x1 in (state_low[:, 0], state_high[:, 0]):
        for x2 in (state_low[:, 1], state_high[:, 1]):
            corners.append(np.sqrt(x1 * x1 + x2 * x2 + 1e-12) - radius - slope[:, 0] * x1 - slope[:, 1] * x2)
    upper = np.max(np.stack(corners), axis=0)
    slack = 1e-13
    return slope, lower - slack, upper + slack


#: the filter's candidate controls of a 1-D box control set: its low vertex, centre and high vertex
CANDIDATE_SIGNS = (-1, 0, 1)


def air3d_candidate_controls(
    system, low: np.ndarray, high: np.ndarray, sign: int, action_slack: float = 2.0**-23
) -> tuple[np.ndarray, np.ndarray]:
    """The interval (N,), (N,) of the candidate u = ``sign`` · (4 + β) over the boxes' β (the
    filter's candidates −ū, 0, +ū for ``sign`` −1, 0, +1), widened by the relative
    ``action_slack`` (default 2⁻²³: the filter hands its action to the env as float32, and the env
    clips it to ±(4 + β) in float64, so the applied u lies within 2⁻²⁴ |u| of the vertex)."""
    beta_low, beta_high = low[:, -1], high[:, -1]
    if sign == 0:
        return np.zeros_like(beta_low), np.zeros_like(beta_high)
    base = float(system.base_turn_rate)
    u_low = down(down(base + beta_low) * (1 - action_slack))
    u_high = up(up(base + beta_high) * (1 + action_slack))
    return (u_low, u_high) if sign > 0 else (-u_high, -u_low)


def air3d_successor_box(
    system, low: np.ndarray, high: np.ndarray, control_low: np.ndarray, control_high: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """A box (N, 4) over (x1, x2, x3, β) holding every explicit Euler successor of length ``dt`` of
    the boxes (N, 4) under every control u ∈ [control_low, control_high] (N,) and every
    disturbance d ∈ [−d̄, d̄], β held constant.

    x1' = x1 + dt (−v_e + v_p cos x3 + u x2), x2' = x2 + dt (v_p sin x3 − u x1), x3' = x3 + dt (d − u).
    Each variable occurs once in each component, so each component's interval is its exact range
    (for a u interval that does not depend on β; a candidate's u does, through β, which makes the
    box a sound over-approximation), up to the outward rounding. x3' is not wrapped: V is
    2π-periodic in x3 (it reads sin x3 and cos x3 only), and the env's wrap (x3' + π) mod 2π − π in
    float64 moves x3' by a multiple of 2π plus an error below 10⁻¹⁴, which the box's 10⁻¹³ slack
    holds; the slack also covers the rounding of the env's own float64 Euler step (a few
    operations per component, each ≤ 1 ulp of numbers below 10).
    """
    x1l, x2l, x3l, bl = (low[:, i] for i in range(4))
    x1h, x2h, x3h, bh = (high[:, i] for i in range(4))
    ul, uh = np.asarray(control_low, dtype=np.float64), np.asarray(control_high, dtype=np.float64)
    ve, vp, dbar = float(system.evader_speed), float(system.pursuer_speed), float(system.pursuer_turn_rate)
    cl, ch = interval_cos(x3l, x3h)
    sl, sh = interval_sin(x3l, x3h)
    ux2 = interval_multiply(ul, uh, x2l, x2h)
    ux1 = interval_multiply(ul, uh, x1l, x1h)
    rates = (
        (down(down(-ve + down(vp * cl)) + ux2[0]), up(up(-ve + up(vp * ch)) + ux2[1])),
        (down(down(vp * sl) - ux1[1]), up(up(vp * sh) - ux1[0])),
        (down(-dbar - uh), up(dbar - ul)),
    )
    slack = 1e-13  # ≥ 200 ulp of the numbers here: also covers its own subtraction's rounding
    out_low = [down(low[:, i] + down(dt * rates[i][0])) - slack for i in range(3)]
    out_high = [up(high[:, i] + up(dt * rates[i][1])) + slack for i in range(3)]
    return np.stack([*out_low, bl], axis=1), np.stack([*out_high, bh], axis=1)


def air3d_successors_beyond(system, point: list[float], control_bound: float, dt: float) -> bool:
    """Whether every box :func:`air3d_successor_box` computes for the state ``point`` (x1, x2, x3,
    β as floats), under any control interval within [−``control_bound``, ``control_bound``], lies
    beyond the model's box in x1 or x2: a few float operations where the box itself costs ~40 numpy
    calls (a filter's state far beyond the box: its successors' bounds are −∞ without a bound).

    |x1'| − |x1| ≤ dt (v_e + v_p + ū |x2|), |x2'| − |x2| ≤ dt (v_p + ū |x1|); the box adds its slack
    10⁻¹³ and a few ulps of outward rounding, which the margin's 10⁻⁹ (absolute and relative) holds.
    NaN coordinates give False."""
    x1, x2 = point[0], point[1]
    ve, vp = float(system.evader_speed), float(system.pursuer_speed)
    reaches = (dt * (ve + vp + control_bound * abs(x2)), dt * (vp + control_bound * abs(x1)))
    for i, (x, reach) in enumerate(zip((x1, x2), reaches, strict=True)):
        margin = reach * (1 + 1e-9) + 1e-9
        if x - margin > float(system.state_high[i]) or x + margin < float(system.state_low[i]):
            return True
    return False


#: l and ∇l over a box of states, by scenario: ``function(system, low, high) → (l_low, l_high, (∇l_low, ∇l_high))``
TARGET_INTERVALS: dict[str, Callable] = {"air3d": air3d_target_interval}
#: linear bounds of l over a box of states, by scenario: ``function(system, low, high) → (g, c_low, c_high)``
TARGET_LINEAR: dict[str, Callable] = {"air3d": air3d_target_linear}
#: the Euler successor box under a control interval and the whole disturbance set, by scenario:
#: ``function(system, low, high, control_low, control_high, dt) → (low, high)``
SUCCESSOR_BOXES: dict[str, Callable] = {"air3d": air3d_successor_box}
#: the filter's candidate controls' intervals over boxes, by scenario: ``function(system, low, high, sign)``
CANDIDATE_CONTROLS: dict[str, Callable] = {"air3d": air3d_candidate_controls}
#: whether every successor box of a state lies beyond the model's box, by scenario (optional: a
#: shortcut, never needed for soundness): ``function(system, point, control_bound, dt) → bool``
SUCCESSORS_BEYOND: dict[str, Callable] = {"air3d": air3d_successors_beyond}
