"""Sound bounds on a trained value network over boxes of (x, β): interval arithmetic, rounded outward.

Why: a sampled certificate says "unsafe states are rare"; a proof needs, for every state of a
box, a lower and an upper bound of V that no state of the box escapes. This module computes
them for the function that the folded float64 weights of :class:`NumpyValueNetwork` define

    V(x; β) = l(x; β) + τ · (h_L @ a + c),   h_k = sin(z_k),   z_k = h_{k−1} @ A_k + c_k,

with z_1 read from the raw features F = [x, sin x, cos x, τ, β] (:mod:`filters.model.numpy_folding`),
in exact real arithmetic, and widens every computed number outward so that the rounding of the
computation itself never makes a bound unsound:

* **interval bound propagation (IBP)**: boxes in midpoint–radius form through every affine layer
  (z_c = c @ A + b, z_r = r @ |A|), sin and cos by their exact range over an interval (the
  endpoints and the critical points kπ/2 inside; [−1, 1] for an interval of 2π or more);
* **the mean-value form**: V(x) ∈ V(m) + Σ_i [∂_i V](B) · (x_i − m_i) with m the box's centre and
  [∂V](B) an interval enclosure of the gradient over the box B, by backpropagating the interval
  cosines through the layers (interval matrix products and interval products). IBP's width
  shrinks linearly with the box but with the constant of the absolute path sum |a|ᵀ|A_L|ᵀ…|A_1|ᵀ,
  which ω0 = 30 makes large; the mean-value width tends to 2 Σ_i |∂_i V(m)| r_i, quadratically
  tighter for small boxes. :meth:`IntervalNetwork.value_bounds` returns the intersection.

Rounding: the elementary operations are :mod:`filters.model.interval_arithmetic`'s (each rounded
outward, its rounding argument stated there); the CROWN back-substitution carries the rounding of
its own matrix products into its constants (:meth:`IntervalNetwork._back_substitute`). The
system's own pieces (l, the candidates, the successor box) are :mod:`filters.model.air3d_bounds`'.

What the bounds do not cover by themselves is the difference between that exact function and a
floating-point *evaluation* of it: :func:`evaluation_error` bounds it a priori (float64 or float32),
for a caller that compares computed values with proved ones.

This module imports numpy, the standard library, the two modules above and
:mod:`filters.model.numpy_network`'s type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from filters.model.air3d_bounds import (
    CANDIDATE_CONTROLS,
    CANDIDATE_SIGNS,
    SUCCESSOR_BOXES,
    TARGET_INTERVALS,
    TARGET_LINEAR,
    air3d_candidate_controls,
    air3d_successor_box,
    air3d_target_interval,
    air3d_target_linear,
)
from filters.model.interval_arithmetic import (
    UNIT_ROUNDOFF,
    down,
    gamma,
    interval_affine,
    interval_cos,
    interval_multiply,
    interval_sin,
    interval_square,
    midpoint_radius,
    sin_relaxation,
    up,
)

if TYPE_CHECKING:
    from filters.model.numpy_network import NumpyValueNetwork

__all__ = [
    "CANDIDATE_CONTROLS",
    "CANDIDATE_SIGNS",
    "SUCCESSOR_BOXES",
    "TARGET_INTERVALS",
    "TARGET_LINEAR",
    "IntervalNetwork",
    "air3d_candidate_controls",
    "air3d_successor_box",
    "air3d_target_interval",
    "air3d_target_linear",
    "evaluation_error",
    "interval_cos",
    "interval_multiply",
    "interval_sin",
    "interval_square",
    "sin_relaxation",
]


def _rows(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """(N, m, H) · (N, H) → (N, m): each row's matrix times its vector."""
    return np.matmul(matrices, vectors[:, :, None])[:, :, 0]


# ----- the network ----------------------------------------------------------------------------
@dataclass
class Forward:
    """One interval forward pass: each layer's pre-activation interval (for the backward pass)."""

    pre_low: list[np.ndarray]
    pre_high: list[np.ndarray]
    correction_low: np.ndarray
    correction_high: np.ndarray


class IntervalNetwork:
    """Sound enclosures of V(x; β) at a fixed τ over boxes of (x, β), from a float64 NumpyValueNetwork.

    Boxes are rows of ``low`` and ``high`` (N, n + p): the states' n coordinates, then β's p.
    """

    def __init__(self, network: NumpyValueNetwork, tau: float | None = None):
        system = network.system
        if network.terminal is not None:
            raise ValueError("interval bounds cover a network without a terminal model (no time-marching)")
        if network.param_encoding != "raw":
            raise ValueError(f"interval bounds need the raw β encoding, not {network.param_encoding!r}")
        if network.dtype != np.float64:
            raise ValueError("interval bounds need the float64 copy (NumpyValueNetwork.from_network(..., np.float64))")
        if system.name not in TARGET_INTERVALS:
            raise ValueError(f"no interval target for {system.name!r}: add it to TARGET_INTERVALS")
        self.network = network
        self.system = system
        self.tau = float(system.horizon if tau is None else tau)
        self.state_dim, self.beta_dim = int(system.state_dim), int(system.beta_dim)
        self._target = TARGET_INTERVALS[system.name]
        periodic = [int(i) for i in system.periodic_dims]
        if np.any(network.first_weight[periodic] != 0):
            # the successor boxes leave periodic coordinates unwrapped: V must read them through sin, cos only
            raise ValueError("interval bounds need a network that reads periodic coordinates through sin and cos only")
        n = self.state_dim
        # the features' τ column is constant: fold τ's row into the first bias, in exact terms
        # (the bias gets an error of one product and one sum, which the affine map's γ term covers
        # only for its own sum, so the extra rounding is carried as a bias radius)
        weight = network.first_weight
        self.first_weight = np.delete(weight, 3 * n, axis=0)  # rows for [x, sin x, cos x, β]
        self.first_bias = network.first_bias + self.tau * weight[3 * n]
        self.first_bias_radius = up(4 * UNIT_ROUNDOFF * (np.abs(network.first_bias) + np.abs(self.tau * weight[3 * n])))
        self.weights = [self.first_weight, *network.hidden_weights]
        self.biases = [self.first_bias, *network.hidden_biases]
        self.absolute = [np.abs(w) for w in self.weights]
        self.output_weight = network.output_weight[:, None]
        self.output_bias = float(network.output_bias)
        self.transposed = [np.ascontiguousarray(w.T) for w in self.weights]
        self.transposed_absolute = [np.abs(w) for w in self.transposed]

    # ----- features ---------------------------------------------------------------------
    def _features(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The feature box [x, sin x, cos x, β] (N, 3n + p) of boxes of (x, β)."""
        n = self.state_dim
        x_low, x_high = low[:, :n], high[:, :n]
        s_low, s_high = interval_sin(x_low, x_high)
        c_low, c_high = interval_cos(x_low, x_high)
        return (
            np.concatenate([x_low, s_low, c_low, low[:, n:]], axis=1),
            np.concatenate([x_high, s_high, c_high, high[:, n:]], axis=1),
        )

    def forward(self, low: np.ndarray, high: np.ndarray) -> Forward:
        """IBP through the layers: the network output's interval and every pre-activation's."""
        h_low, h_high = self._features(low, high)
        pre_low, pre_high = [], []
        for k, (weight, bias, absolute) in enumerate(zip(self.weights, self.biases, self.absolute, strict=True)):
            z_low, z_high = interval_affine(h_low, h_high, weight, bias, absolute)
            if k == 0:
                z_low, z_high = down(z_low - self.first_bias_radius), up(z_high + self.first_bias_radius)
            pre_low.append(z_low)
            pre_high.append(z_high)
            h_low, h_high = interval_sin(z_low, z_high)
        out_low, out_high = interval_affine(h_low, h_high, self.output_weight, self.output_bias)
        return Forward(pre_low, pre_high, out_low[:, 0], out_high[:, 0])

    def _value_from_correction(self, low, high, correction_low, correction_high):
        target_low, target_high, _ = self._target(self.system, low[:, : self.state_dim], high[:, : self.state_dim])
        tau = self.tau
        return down(target_low + down(tau * correction_low)), up(target_high + up(tau * correction_high))

    def ibp_bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """V's enclosure by plain interval propagation."""
        low, high = self._check(low, high)
        forward = self.forward(low, high)
        return self._value_from_correction(low, high, forward.correction_low, forward.correction_high)

    def gradient_bounds(self, low: np.ndarray, high: np.ndarray, forward: Forward | None = None):
        """An enclosure of ∂V/∂(x, β) (N, n + p) over each box: interval backpropagation of the
        interval cosines of the forward pass."""
        low, high = self._check(low, high)
        forward = self.forward(low, high) if forward is None else forward
        n, p = self.state_dim, self.beta_dim
        cos_low, cos_high = interval_cos(forward.pre_low[-1], forward.pre_high[-1])
        a = self.output_weight[:, 0]
        g = interval_multiply(cos_low, cos_high, a[None, :], a[None, :])
        for k in range(len(self.weights) - 1, 0, -1):
            g = interval_affine(g[0], g[1], self.transposed[k], 0.0, self.transposed_absolute[k])
            cl, ch = interval_cos(forward.pre_low[k - 1], forward.pre_high[k - 1])
            g = interval_multiply(g[0], g[1], cl, ch)
        d_low, d_high = interval_affine(g[0], g[1], self.transposed[0], 0.0, self.transposed_absolute[0])
        # chain rule of the features: ∂/∂x_i = ∂_x + ∂_sin · cos x_i − ∂_cos · sin x_i; ∂/∂β = ∂_β
        x_low, x_high = low[:, :n], high[:, :n]
        s_low, s_high = interval_sin(x_low, x_high)
        c_low, c_high = interval_cos(x_low, x_high)
        from_sin = interval_multiply(d_low[:, n : 2 * n], d_high[:, n : 2 * n], c_low, c_high)
        from_cos = interval_multiply(d_low[:, 2 * n : 3 * n], d_high[:, 2 * n : 3 * n], s_low, s_high)
        state_low = down(down(d_low[:, :n] + from_sin[0]) - from_cos[1])
        state_high = up(up(d_high[:, :n] + from_sin[1]) - from_cos[0])
        tau = self.tau
        _, _, (target_low, target_high) = self._target(self.system, x_low, x_high)
        beta = slice(3 * n, 3 * n + p)
        grad_low = np.concatenate([down(target_low + down(tau * state_low)), down(tau * d_low[:, beta])], 1)
        grad_high = np.concatenate([up(target_high + up(tau * state_high)), up(tau * d_high[:, beta])], 1)
        return grad_low, grad_high

    # ----- linear bounds (CROWN-style back-substitution) ------------------------------------
    def _back_substitute(self, coefficients, constant, layer, relaxations, magnitudes, feature_magnitude):
        """Rewrite ``coefficients · h_{layer−1} + constant`` (h: the sines of layer ``layer − 1``'s
        pre-activations) as a linear function of the features, through the sine relaxations of
        the layers below and their affine maps.

        ``coefficients`` (1, m, H): m expressions; ``constant`` (m,). Returns (M (N, m, d), lower
        constant, upper constant) with M · F + lower ≤ expression ≤ M · F + upper for every feature
        vector F of the box. Rounding: the matrix M need not be the exact product (any M with its
        constants is a valid bound as long as the constants absorb the difference): each step adds
        the error of its products to the constants, bounded with |z_j| ≤ ``magnitudes[j]``,
        |sin| ≤ 1 and |F| ≤ ``feature_magnitude``, and the constants' own sums are widened by
        γ_k times the sum of the magnitudes of everything added to them.
        """
        unit = UNIT_ROUNDOFF
        count = relaxations[0][0].shape[0]
        m = coefficients.shape[1]
        middle = np.broadcast_to(np.asarray(constant, dtype=np.float64), (count, m)).copy()
        radius = np.zeros((count, m))
        added = np.abs(middle)  # the magnitudes of every term summed into the constants
        additions = 1
        matrix = np.broadcast_to(coefficients, (count, *coefficients.shape[1:]))
        for j in range(layer - 1, -1, -1):
            slope, b_low, b_high = relaxations[j]  # (N, H_j)
            width = slope.shape[1]
            # sin z_j ∈ λ z_j + [b_low, b_high] = λ z_j + b_c ± b_r: the constant takes M b_c ± |M| b_r
            # (and the dot products' rounding, γ |M| max |b|)
            b_centre = 0.5 * (b_low + b_high)
            b_radius = np.maximum(up(b_high - b_centre), up(b_centre - b_low))
            b_size = np.maximum(np.abs(b_low), np.abs(b_high))
            absolute = np.abs(matrix)
            middle += _rows(matrix, b_centre)
            intercepts = _rows(absolute, b_size)  # ≥ |M b_c|
            radius += _rows(absolute, b_radius) + gamma(width + 2) * intercepts
            scaled = matrix * slope[:, None, :]
            absolute_scaled = np.abs(scaled)
            # z_j = h_{j−1} A_j + c_j: the constant takes M λ c_j, the matrix becomes M λ A_jᵀ. The
            # errors, each against |z_j| ≤ magnitudes[j], |h_{j−1}| ≤ 1 or |F| ≤ its magnitude:
            # M λ rounds once (≤ 2u |M λ|), M λ c_j's sum (γ |M λ| |c_j|), M λ A_jᵀ's sums
            # (γ |M λ| |A_j|ᵀ |h_{j−1}|)
            bias = self.biases[j]
            middle += scaled @ bias
            biases = absolute_scaled @ np.abs(bias)  # ≥ |M λ c_j|
            if j == 0:  # the features below layer 1, and the folded first bias's own radius
                below = feature_magnitude @ self.absolute[0]
                radius += absolute_scaled @ self.first_bias_radius
            else:
                below = np.broadcast_to(self.absolute[j].sum(axis=0), (count, width))
            radius += _rows(absolute_scaled, 2 * unit * magnitudes[j] + gamma(width + 2) * below)
            radius += gamma(width + 2) * biases
            added = added + intercepts + biases
            additions += 3
            rows = scaled.shape[1]
            matrix = (scaled.reshape(count * rows, width) @ self.transposed[j]).reshape(count, rows, -1)
        lower, upper = middle, middle
        radius = radius + gamma(additions + 2) * (added + radius)
        return matrix, down(lower - radius), up(upper + radius)

    @staticmethod
    def _concretize(matrix, lower, upper, f_low, f_high):
        """The range of M · F + [lower, upper] over the feature boxes (M: (N, m, d)), rounded outward."""
        centre, radius = midpoint_radius(f_low, f_high)
        middle = np.einsum("nmd,nd->nm", matrix, centre)
        absolute = np.abs(matrix)
        spread = np.einsum("nmd,nd->nm", absolute, radius)
        error = gamma(matrix.shape[2] + 2) * np.einsum("nmd,nd->nm", absolute, np.abs(centre))
        spread = (spread + error) * (1 + gamma(matrix.shape[2] + 4))
        return down(down(middle + lower) - spread), up(up(middle + upper) + spread)

    def crown_bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """V's enclosure by linear bounds: every layer's pre-activations bounded by back-substitution
        through the sine relaxations below it (intersected with IBP's), then V = l + τ · output with
        l's own linear bounds (:data:`TARGET_LINEAR`) added before the features' box is applied."""
        low, high = self._check(low, high)
        f_low, f_high = self._features(low, high)
        feature_magnitude = np.maximum(np.abs(f_low), np.abs(f_high))
        z_low, z_high = interval_affine(f_low, f_high, self.weights[0], self.biases[0], self.absolute[0])
        z_low, z_high = down(z_low - self.first_bias_radius), up(z_high + self.first_bias_radius)
        relaxations = [sin_relaxation(z_low, z_high)]
        magnitudes = [np.maximum(np.abs(z_low), np.abs(z_high))]
        ibp_low, ibp_high = interval_sin(z_low, z_high)
        for k in range(1, len(self.weights)):
            # IBP's bounds of this layer, then the linear ones, and the tighter of the two
            i_low, i_high = interval_affine(ibp_low, ibp_high, self.weights[k], self.biases[k], self.absolute[k])
            matrix, lower, upper = self._back_substitute(
                self.transposed[k][None], self.biases[k], k, relaxations, magnitudes, feature_magnitude
            )
            l_low, l_high = self._concretize(matrix, lower, upper, f_low, f_high)
            z_low, z_high = np.maximum(i_low, l_low), np.minimum(i_high, l_high)
            relaxations.append(sin_relaxation(z_low, z_high))
            magnitudes.append(np.maximum(np.abs(z_low), np.abs(z_high)))
            ibp_low, ibp_high = interval_sin(z_low, z_high)
        output = self.output_weight.T[None]  # (1, 1, H)
        matrix, lower, upper = self._back_substitute(
            output, np.array([self.output_bias]), len(self.weights), relaxations, magnitudes, feature_magnitude
        )
        # V = l + τ · output: τ scales the output's bound; l's slope joins the state columns
        tau = self.tau
        n = self.state_dim
        slope, t_low, t_high = TARGET_LINEAR[self.system.name](self.system, low[:, :n], high[:, :n])
        if tau < 0:
            raise ValueError(f"τ must be non-negative, got {tau}")
        scaled = tau * matrix[:, 0, :]
        padded = np.zeros_like(scaled)
        padded[:, :n] = slope
        combined = scaled + padded
        scaled_low, scaled_high = down(tau * lower[:, 0]), up(tau * upper[:, 0])
        # τ M and τ M + g each round once (≤ u of their parts' sizes): against |F| ≤ its magnitude
        error = 4 * UNIT_ROUNDOFF * ((np.abs(scaled) + np.abs(padded)) * feature_magnitude).sum(axis=1)
        v_low, v_high = self._concretize(
            combined[:, None, :],
            down(scaled_low + t_low - error)[:, None],
            up(scaled_high + t_high + error)[:, None],
            f_low,
            f_high,
        )
        return v_low[:, 0], v_high[:, 0]

    def mean_value_bounds(self, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """V's enclosure by the mean-value form V(m) + [∇V](B) · (x − m), intersected with IBP's."""
        low, high = self._check(low, high)
        forward = self.forward(low, high)
        v_low, v_high = self._value_from_correction(low, high, forward.correction_low, forward.correction_high)
        centre, radius = midpoint_radius(low, high)
        # V at the centre, as an interval (the centre is a degenerate box: only rounding widens it)
        at = self.forward(centre, centre)
        c_low, c_high = self._value_from_correction(centre, centre, at.correction_low, at.correction_high)
        g_low, g_high = self.gradient_bounds(low, high, forward)
        slope = np.maximum(np.abs(g_low), np.abs(g_high))
        spread = up((slope * radius).sum(axis=1) * (1 + 2 * gamma(low.shape[1] + 1)))
        return np.maximum(v_low, down(c_low - spread)), np.minimum(v_high, up(c_high + spread))

    def value_bounds(
        self, low: np.ndarray, high: np.ndarray, method: str = "crown", chunk: int = 64
    ) -> tuple[np.ndarray, np.ndarray]:
        """V's enclosure over each box (N,), (N,) by ``method``: "ibp", "mean_value" (∩ IBP) or
        "crown" (the linear bounds ∩ IBP), in chunks of ``chunk`` boxes (CROWN's working set is
        chunk · H² numbers per layer)."""
        low, high = self._check(low, high)
        if method == "ibp":
            return self.ibp_bounds(low, high)
        if method == "mean_value":
            return self.mean_value_bounds(low, high)
        if method != "crown":
            raise ValueError(f"method must be 'ibp', 'mean_value' or 'crown', got {method!r}")
        v_low, v_high = np.empty(len(low)), np.empty(len(low))
        for begin in range(0, len(low), chunk):
            part = slice(begin, begin + chunk)
            c_low, c_high = self.crown_bounds(low[part], high[part])
            i_low, i_high = self.ibp_bounds(low[part], high[part])
            v_low[part], v_high[part] = np.maximum(c_low, i_low), np.minimum(c_high, i_high)
        return v_low, v_high

    def successor_box(self, low, high, control_low, control_high, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The box of every Euler successor of the boxes under u ∈ [control_low, control_high] and
        every disturbance (:data:`SUCCESSOR_BOXES`)."""
        if self.system.name not in SUCCESSOR_BOXES:
            raise ValueError(f"no successor box for {self.system.name!r}: add it to SUCCESSOR_BOXES")
        low, high = self._check(low, high)
        return SUCCESSOR_BOXES[self.system.name](self.system, low, high, control_low, control_high, dt)

    def candidate_controls(self, low, high, sign: int) -> tuple[np.ndarray, np.ndarray]:
        """The interval of the filter's candidate ``sign`` (−1, 0, +1: low vertex, centre, high
        vertex of the control set) over the boxes (:data:`CANDIDATE_CONTROLS`)."""
        if self.system.name not in CANDIDATE_CONTROLS:
            raise ValueError(f"no candidate controls for {self.system.name!r}: add them to CANDIDATE_CONTROLS")
        low, high = self._check(low, high)
        return CANDIDATE_CONTROLS[self.system.name](self.system, low, high, sign)

    def successor_bounds(
        self, low: np.ndarray, high: np.ndarray, sign: int, dt: float, method: str = "crown"
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """V's enclosure over every Euler successor (every disturbance) of the boxes under the
        candidate ``sign``: (V low, V high, successor box low, high)."""
        low, high = self._check(low, high)
        s_low, s_high = self.successor_box(low, high, *self.candidate_controls(low, high, sign), dt)
        v_low, v_high = self.value_bounds(s_low, s_high, method)
        return v_low, v_high, s_low, s_high

    def _check(self, low, high) -> tuple[np.ndarray, np.ndarray]:
        low = np.atleast_2d(np.asarray(low, dtype=np.float64))
        high = np.atleast_2d(np.asarray(high, dtype=np.float64))
        width = self.state_dim + self.beta_dim
        if low.shape != high.shape or low.shape[1] != width:
            raise ValueError(f"boxes must be (N, {width}) arrays of equal shape, got {low.shape} and {high.shape}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
            raise ValueError("boxes need finite bounds with low ≤ high")
        return low, high


def evaluation_error(network: NumpyValueNetwork, tau: float, dtype: type[np.floating] = np.float64) -> float:
    """An a-priori bound on |computed V − exact V| for the network evaluated in ``dtype`` by
    :class:`NumpyValueNetwork`'s passes from its folded float64 weights (a float32 copy rounds
    them once more), anywhere.

    Forward error analysis with |sin| ≤ 1 and sin, cos 1-Lipschitz: with e_k the bound on the
    error of layer k's pre-activations, e_1 ≤ γ_{d+1} (|F|ᵀ|A_1| + |c_1|) + u_w (|F|ᵀ|A_1| + |c_1|)
    (the weights' own rounding to ``dtype``) + |A_1|ᵀ e_F (e_F: the features' rounding), and
    e_k ≤ |A_k|ᵀ (e_{k−1} + s) + (γ_H + u_w) (|A_k|ᵀ 1 + |c_k|), with s the sine's own error;
    the output adds |a|ᵀ (e_L + s) + (γ_H + u_w)(|a|ᵀ 1 + |c|), and V adds l's and τ·'s roundings.
    Taken componentwise (a vector per layer), then the maximum, times a safety factor of 2.
    """
    unit = float(np.finfo(dtype).eps) / 2
    weight_unit = 0.0 if np.dtype(dtype) == np.float64 else unit
    trig = 8 * unit  # numpy's sin and cos in dtype: within 4 ulp, and an ulp of [−1, 1] is at most 2u
    n = int(network.system.state_dim)
    first = network.first_weight
    absolute = np.abs(first)
    # |F| per feature: the state box's magnitudes, 1 for sin and cos, |τ|, β's bound
    system = network.system
    state_magnitude = np.maximum(np.abs(system.state_low), np.abs(system.state_high))
    param_magnitude = np.maximum(np.abs(system.beta_low), np.abs(system.beta_high))
    features = np.concatenate([state_magnitude, np.ones(2 * n), [abs(tau)], param_magnitude])
    # the features' own rounding: sin and cos, and x, τ, β cast to dtype
    feature_error = np.concatenate([np.zeros(n), np.full(2 * n, trig), [0.0], np.zeros(len(param_magnitude))])
    feature_error = feature_error + weight_unit * features
    d = first.shape[0]
    size = features @ absolute + np.abs(network.first_bias)
    error = (gamma(d + 1, unit) + weight_unit) * size + feature_error @ absolute
    for weight, bias in zip(network.hidden_weights, network.hidden_biases, strict=True):
        absolute = np.abs(weight)
        size = absolute.sum(axis=0) + np.abs(bias)
        error = (error + trig) @ absolute + (gamma(weight.shape[0] + 1, unit) + weight_unit) * size
    a = np.abs(network.output_weight)
    size = a.sum() + abs(network.output_bias)
    output = float((error + trig) @ a + (gamma(len(a) + 1, unit) + weight_unit) * size)
    # V = l + τ · output: l's few roundings (≤ 8 u · (1 + |l|), |l| ≤ 2 here) and the product's and sum's
    target_error = 8 * unit * 4
    return 2.0 * (abs(tau) * output * (1 + 2 * unit) + target_error + 2 * unit * (size * abs(tau) + 4))
