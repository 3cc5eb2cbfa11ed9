"""The large-batch path of :class:`~filters.model.numpy_network.NumpyValueNetwork`: one chunk of a
batch at a time, through the reused buffers of the thread that takes it.

Why: a large batch is split into chunks that worker threads take one at a time
(:mod:`filters.model.chunk_pool`). Each chunk runs through preallocated arrays of its thread, with
each layer's bias as a last row of its weight (the buffers carry a column of ones), so that no
layer allocates and each costs one matmul and its sines (and cosines, for the gradient). Folding
the biases into the matmuls changes V in its last float32 bits, which is why the small batches
(the filter's per-step queries) take the network's plain pass instead.

:class:`ChunkedPasses` is a mixin of NumpyValueNetwork: it reads the network's folded arrays
(``first_weight``, ``hidden_weights``, ``output_weight``, ...) and its l and ∇l
(``_target_with_gradient``). It imports only numpy and the standard library.
"""

from __future__ import annotations

import threading

import numpy as np

#: batches of more states than this are split into chunks of this many (value and gradient keep
#: every layer's cosines: at 1,024 states a layer is 0.5 MB of float32, cache-resident)
GRADIENT_CHUNK = 1_024
#: the forward pass alone keeps two layers: larger chunks
VALUE_CHUNK = 4_096


class _ChunkBuffers:
    """One thread's scratch arrays for chunks of up to ``rows`` states, reused from chunk to chunk.

    The feature and hidden-activation buffers carry a last column of ones, so that each layer's
    bias rides in its matmul (one pass over the activations fewer per layer)."""

    def __init__(self, rows: int, feature_dim: int, width: int, layers: int, dtype: np.dtype, gradient: bool):
        self.features = np.zeros((rows, feature_dim + 1), dtype)
        self.features[:, -1] = 1.0
        self.hidden = [np.ones((rows, width + 1), dtype) for _ in range(2)]
        self.work = [np.empty((rows, width), dtype) for _ in range(2 if gradient else 1)]
        self.cosines = [np.empty((rows, width), dtype) for _ in range(layers if gradient else 0)]


class ChunkedPasses:
    """V, and V with ∂V/∂x, of chunks of a batch through per-thread buffers (a mixin of NumpyValueNetwork)."""

    def _prepare_chunks(self) -> None:
        """The chunk path's arrays, made once from the folded weights: the biases as a last row of
        each weight (the buffers carry a column of ones), the output weight folded into the first
        backward product ((cos z ⊙ w) Wᵀ = cos z (diag(w) Wᵀ)), and a home for per-thread buffers."""
        widths = {self.first_bias.shape[0]} | {w.shape[1] for w in self.hidden_weights}
        self._uniform_width = len(widths) == 1 and all(w.shape[0] == w.shape[1] for w in self.hidden_weights)
        self._first_weight_ext = np.ascontiguousarray(np.vstack([self.first_weight, self.first_bias]))
        self._hidden_weights_ext = [
            np.ascontiguousarray(np.vstack([w, b]))
            for w, b in zip(self.hidden_weights, self.hidden_biases, strict=True)
        ]
        self._output_ext = np.append(self.output_weight, self.output_bias).astype(self.dtype)
        last = self.hidden_weights_t[-1] if self.hidden_weights else self.first_weight_state_t
        self._last_backward = np.ascontiguousarray(self.output_weight[:, None] * last)
        self._periodic = tuple(int(i) for i in self.system.periodic_dims)
        self._thread_buffers = threading.local()

    def _buffers(self, rows: int, gradient: bool) -> _ChunkBuffers:
        """This thread's buffers for chunks of ``rows`` states (made on first use)."""
        key = (rows, gradient)
        cache = getattr(self._thread_buffers, "cache", None)
        if cache is None:
            cache = self._thread_buffers.cache = {}
        buffers = cache.get(key)
        if buffers is None:
            width, layers = self.first_bias.shape[0], 1 + len(self.hidden_weights)
            feature_dim = self.first_weight.shape[0]
            buffers = cache[key] = _ChunkBuffers(rows, feature_dim, width, layers, self.dtype, gradient)
        return buffers

    def _fill_features(
        self, buffers: _ChunkBuffers, states: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
        """The chunk's F = [x, sin x, cos x, τ, β, 1] in the buffer (sin/cos of the periodic states
        only: the other columns' weight rows are zero, and their buffer columns stay zero), and
        the periodic columns' float64 sin and cos."""
        rows, n = len(states), self.state_dim
        features = buffers.features[:rows]
        features[:, :n] = states
        trig = {}
        for i in self._periodic:
            sin_i, cos_i = np.sin(states[:, i]), np.cos(states[:, i])
            features[:, n + i], features[:, 2 * n + i] = sin_i, cos_i
            trig[i] = (sin_i, cos_i)
        features[:, 3 * n] = tau
        if self.param_encoding != "raw":
            params = np.asarray(self.system.network_params(params, self.param_encoding), dtype=np.float64)
        features[:, 3 * n + 1 : -1] = params
        return features, trig

    def _chunk_value(self, states, tau, params, begin: int, end: int, value: np.ndarray) -> None:
        """V of states[begin:end] into value[begin:end]."""
        x, t, p = states[begin:end], tau[begin:end], params[begin:end]
        buffers = self._buffers(VALUE_CHUNK, gradient=False)
        features, _ = self._fill_features(buffers, x, t, p)
        correction = self._chunk_forward(buffers, features, end - begin) @ self._output_ext
        value[begin:end] = self.system.terminal_value(x, p) + t * correction

    def _chunk_forward(
        self, buffers: _ChunkBuffers, features: np.ndarray, rows: int, cosines: list[np.ndarray] | None = None
    ) -> np.ndarray:
        """The chunk's last hidden layer (rows, H + 1: the sines and the column of ones), computed
        through the buffers; each layer's cos z into ``cosines`` where given (the backward pass)."""
        width, work = self.first_bias.shape[0], buffers.work[0][:rows]
        inputs = features
        for k, weight in enumerate([self._first_weight_ext, *self._hidden_weights_ext]):
            np.matmul(inputs, weight, out=work)
            if cosines is not None:
                np.cos(work, out=cosines[k])
            inputs = buffers.hidden[k % 2][:rows]
            np.sin(work, out=inputs[:, :width])
        return inputs

    def _chunk_value_and_gradient(
        self, states, tau, params, begin: int, end: int, value: np.ndarray, gradient: np.ndarray
    ) -> None:
        """V and ∂V/∂x of states[begin:end] into value[begin:end] and gradient[begin:end]."""
        x, t, p = states[begin:end], tau[begin:end], params[begin:end]
        correction, network_gradient = self._chunk_correction_and_gradient(x, t, p)
        target, target_gradient = self._target_with_gradient(x, p)
        value[begin:end] = target + t * correction
        np.add(network_gradient, target_gradient, out=gradient[begin:end])

    def _chunk_correction_and_gradient(
        self, x: np.ndarray, t: np.ndarray, p: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The chunk's network output h_L @ a + c and τ · ∂(that)/∂x, through this thread's buffers."""
        buffers = self._buffers(GRADIENT_CHUNK, gradient=True)
        rows, n = len(x), self.state_dim
        features, trig = self._fill_features(buffers, x, t, p)
        cosines = [c[:rows] for c in buffers.cosines]
        correction = self._chunk_forward(buffers, features, rows, cosines) @ self._output_ext
        # backward: g ← (g Wᵀ) ⊙ cos z of the layer below, starting from cos z_last (w_out folded)
        g = cosines[-1]
        backward = [self._last_backward] + self.hidden_weights_t[-2::-1]
        for k, matrix in enumerate(backward[: len(self.hidden_weights)]):
            out = buffers.work[k % 2][:rows]
            np.matmul(g, matrix, out=out)
            out *= cosines[-2 - k]
            g = out
        raw = g @ (self.first_weight_state_t if self.hidden_weights else self._last_backward)  # (rows, 3n)
        network_gradient = raw[:, :n].astype(np.float64)
        for i, (sin_i, cos_i) in trig.items():
            network_gradient[:, i] += raw[:, n + i] * cos_i - raw[:, 2 * n + i] * sin_i
        network_gradient *= t[:, None]
        return correction, network_gradient
