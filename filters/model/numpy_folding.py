"""The weights of a torch ValueNetwork folded into the arrays that NumpyValueNetwork queries.

Why: folding once at copy time leaves a query one concatenation, then one matmul and two ufuncs
per layer (see :class:`~filters.model.numpy_network.NumpyValueNetwork`): ω0 goes into each
layer's weights and bias, the input encoding's affine scale and its choice of periodic columns
into the first layer's rows, and s / T into the output layer. torch is imported only inside
:func:`fold_weights`, so importing this module costs the numpy query path nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from filters.model.network import ValueNetwork


class FoldedWeights(NamedTuple):
    """The folded float64 arrays, in the order NumpyValueNetwork takes them."""

    first_weight: np.ndarray  # (3n + 1 + p, H): rows for F = [x, sin x, cos x, τ, β]
    first_bias: np.ndarray  # (H,)
    hidden_weights: list[np.ndarray]  # (H, H) each, ω0 Wᵀ
    hidden_biases: list[np.ndarray]  # (H,) each, ω0 b
    output_weight: np.ndarray  # (H,), times s / T
    output_bias: float  # times s / T


def fold_weights(network: ValueNetwork) -> FoldedWeights:
    """The folded weights of a ValueNetwork, computed in float64 (a training-form network, with
    relative inputs, is read as ``network.folded()``, the plain network it exports)."""
    import torch  # only here: the query path never touches torch

    def array(tensor: torch.Tensor) -> np.ndarray:
        return tensor.detach().to("cpu", torch.float64).numpy().copy()

    if network.relative_inputs:
        network = network.folded()
    system = network.system
    n = system.state_dim
    layers = list(network.layers)
    # β's features as the network reads them (system.network_params may hold more than β)
    p = network.input_dim - (len(network.linear_index) + 2 * len(network.periodic_index) + 1)
    omega = [float(layer.omega0) for layer in layers]
    scale, shift = array(network.feature_scale), array(network.feature_shift)
    periodic, linear = np.array(network.periodic_index.tolist(), int), np.array(network.linear_index.tolist(), int)
    # raw feature order of ValueNetwork.encode → row of F = [x (n), sin x (n), cos x (n), τ, β (p)]
    rows = np.concatenate([linear, n + periodic, 2 * n + periodic, [3 * n], 3 * n + 1 + np.arange(p)])
    weight, bias = array(layers[0].linear.weight), array(layers[0].linear.bias)  # (H, d), (H,)
    first_weight = np.zeros((3 * n + 1 + p, weight.shape[0]))
    first_weight[rows] = omega[0] * (weight * scale[None, :]).T
    first_bias = omega[0] * (weight @ shift + bias)
    hidden = list(zip(omega[1:], layers[1:], strict=True))
    hidden_weights = [omega_k * array(layer.linear.weight).T for omega_k, layer in hidden]
    hidden_biases = [omega_k * array(layer.linear.bias) for omega_k, layer in hidden]
    factor = float(network.value_scale) / float(network.local_horizon)
    output_weight = factor * array(network.output.weight)[0]
    output_bias = factor * float(array(network.output.bias)[0])
    return FoldedWeights(first_weight, first_bias, hidden_weights, hidden_biases, output_weight, output_bias)
