"""A torch-free copy of a trained ValueNetwork, in numpy: every CPU query of a ValueFunction.

Why: torch runs the tiny (N×128)·(128×128) matmuls of a single filter query on its OpenMP pool,
which costs 2–7 ms instead of 0.3 ms when another process keeps a core busy; its pool splits a
large batch evenly and waits for the slowest thread at every op; and a process forked after the
parent used that pool (gymnasium's async vector envs) can deadlock inside torch. This module
evaluates the same function with numpy, so none of that applies:

    V(x, τ; β) = l(x; β) + (τ / T) · s · NN(encode(x, τ, β))

with the SIREN layers sin(ω0 (W h + b)) and a linear output layer, and its gradient ∂V/∂x by
analytic backpropagation through the layers and the input encoding, plus ∇l.

Like ``ValueNetwork.forward``, the queries take states as they are (no wrapping of periodic
coordinates: the network sees them through sin/cos, and no shipped target depends on them).
torch is imported only inside :meth:`NumpyValueNetwork.from_network`, to read the weights.

Each query holds numpy's OpenBLAS at one thread, which has the same weakness from N ≈ 32 on
(:mod:`filters.model.blas_threads`; ``single_thread_blas=False`` leaves it alone). Large batches
are split into chunks that worker threads take one at a time (:mod:`filters.model.chunk_pool`),
each through its own reused buffers.

At run time this module and those two import only numpy, the standard library and each other.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from filters.model.blas_threads import numpy_blas_limit
from filters.model.chunk_pool import run_in_chunks

if TYPE_CHECKING:
    from filters.model.network import ValueNetwork
    from safe_envs.systems import ControlAffineSystem

FD_RELATIVE_STEP = 1e-6
"""Central-difference step for ∇l, as a fraction of each state's range (high − low)."""

#: batches of more states than this are split into chunks of this many (value and gradient keep
#: every layer's cosines: at 1,024 states a layer is 0.5 MB of float32, cache-resident)
GRADIENT_CHUNK = 1_024
#: the forward pass alone keeps two layers: larger chunks
VALUE_CHUNK = 4_096
#: batches of at least this many states keep their value pass for a gradient query of the same
#: inputs (below it, the copies and comparisons would cost about what they save; 16 covers
#: SB3's usual 16 training envs, whose worst-case pursuer asks ∇V where the filter just asked V)
MEMO_ROWS = 16
#: how many of a thread's last value passes it keeps (a filter's check, then its look-ahead's
#: successors, come before the opponent's gradient query of the first)
MEMO_ENTRIES = 3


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


class NumpyValueNetwork:
    """V and ∂V/∂x of a ValueNetwork in numpy (float64 unless told otherwise), vectorised over the batch.

    The constants are folded at construction so that a query is one concatenation, one matmul
    plus two ufuncs per layer forward, and one multiply plus one matmul per layer backward:

    * layer k:  z_k = h_{k−1} @ A_k + c_k  with  A_k = ω0 W_kᵀ,  c_k = ω0 b_k;
    * layer 1 reads the raw features F = [x, sin x, cos x, τ, β] (sin/cos of *all* n states,
      with zero weight rows for the non-periodic ones), so the affine encoding and the choice
      of periodic columns live in A_1 and c_1, and no per-call index selection is needed;
    * the output layer carries s / T:  τ · (h_L @ a + c) is the whole correction term.
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        first_weight: np.ndarray,
        first_bias: np.ndarray,
        hidden_weights: list[np.ndarray],
        hidden_biases: list[np.ndarray],
        output_weight: np.ndarray,
        output_bias: float,
        dtype: type[np.floating] = np.float64,
        single_thread_blas: bool = True,
        param_encoding: str = "raw",
        terminal: NumpyValueNetwork | None = None,
        terminal_horizon: float = 0.0,
    ):
        """Take already folded weight arrays (see the class docstring); use :meth:`from_network`.

        ``single_thread_blas`` holds numpy's OpenBLAS at one thread during each query (see the
        module docstring); pass False to leave its thread count alone. ``terminal`` (a copy of
        the terminal model of horizon ``terminal_horizon`` = T1, time-marching) takes l's place:
        V = V1(x, min(τ, T1)) + max(τ − T1, 0) · (h_L @ a + c), with s / (T − T1) in a and c.
        """
        self.system = system
        self.terminal = terminal
        self.terminal_horizon = float(terminal_horizon)
        if param_encoding != "raw":
            system.check_network_encoding(param_encoding)
        self.param_encoding = param_encoding  # not "raw": β enters as system.network_params(β, param_encoding)
        self.dtype = np.dtype(dtype)
        self._blas_limit = numpy_blas_limit() if single_thread_blas else contextlib.nullcontext()
        self.state_dim = int(system.state_dim)
        self.param_dim = int(system.param_dim)
        n = self.state_dim
        self.first_weight = np.ascontiguousarray(first_weight, dtype=self.dtype)  # (3n + 1 + p, H)
        self.first_bias = np.ascontiguousarray(first_bias, dtype=self.dtype)  # (H,)
        # backward through layer 1 needs only the state rows, transposed: (H, 3n)
        self.first_weight_state_t = np.ascontiguousarray(self.first_weight[: 3 * n].T)
        self.hidden_weights = [np.ascontiguousarray(w, dtype=self.dtype) for w in hidden_weights]  # (H, H) each
        self.hidden_biases = [np.ascontiguousarray(b, dtype=self.dtype) for b in hidden_biases]
        self.hidden_weights_t = [np.ascontiguousarray(w.T) for w in self.hidden_weights]
        self.output_weight = np.ascontiguousarray(output_weight, dtype=self.dtype)  # (H,)
        self.output_bias = self.dtype.type(output_bias)
        # OpenBLAS splits a matmul over threads only once M·N·K exceeds 2^18: below this batch size
        # the thread limit is not needed (and its ~3 µs are saved)
        width = max(w.shape[1] for w in self.hidden_weights) if self.hidden_weights else self.first_bias.shape[0]
        self._threaded_batch = max(1, (1 << 18) // (width * width))
        self._target_gradient: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = (
            None if system.has_constraint else getattr(system, "target_gradient", None)
        )
        # one (2n + 1, 1, n) block of offsets: row 0 is the point itself, then +h_i e_i, then −h_i e_i
        step = FD_RELATIVE_STEP * (np.asarray(system.state_high, np.float64) - np.asarray(system.state_low, np.float64))
        offsets = np.zeros((2 * n + 1, 1, n))
        offsets[1 : n + 1, 0] = np.diag(step)
        offsets[n + 1 :, 0] = -np.diag(step)
        self._fd_offsets = offsets
        self._fd_inverse_width = (0.5 / step)[:, None]  # (n, 1): 1 / (2 h_i)
        # the large-batch path (chunks over threads): the biases as a last row of each weight (the
        # buffers carry a column of ones), the output weight folded into the first backward product
        # ((cos z ⊙ w) Wᵀ = cos z (diag(w) Wᵀ)), and per-thread buffers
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
        self._periodic = tuple(int(i) for i in system.periodic_dims)
        self._thread_buffers = threading.local()
        self._forward_memo = threading.local()

    @classmethod
    def from_network(
        cls, network: ValueNetwork, dtype: type[np.floating] = np.float64, single_thread_blas: bool = True
    ) -> NumpyValueNetwork:
        """Copy (and fold, in float64) the weights of a torch ValueNetwork once, as numpy arrays.

        ``dtype`` is the precision of the network arithmetic. float64 (the default) agrees with
        a float64 torch copy to ~1e-15. float32 matches the torch model's own precision (~1e-6
        on V) and is several times faster from N ≈ 16 on, because numpy's float64 sin/cos are
        scalar libm calls (~15 ns each, 6·H·N per query) while its float32 ones are vectorised.
        Either way the inputs, the encoding, l and ∇l stay float64 and the outputs are float64.
        """
        import torch  # only here: the query path never touches torch

        def array(tensor: torch.Tensor) -> np.ndarray:
            return tensor.detach().to("cpu", torch.float64).numpy().copy()

        if network.relative_inputs:  # a training-form network: read it as the plain one it exports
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
        return cls(
            system,
            first_weight,
            first_bias,
            hidden_weights,
            hidden_biases,
            output_weight,
            output_bias,
            dtype,
            single_thread_blas,
            network.param_encoding,
            None if network.terminal is None else cls.from_network(network.terminal, dtype, single_thread_blas),
            network.terminal_horizon,
        )

    # ----- queries ------------------------------------------------------------------------
    def encode_params(self, params: np.ndarray) -> np.ndarray:
        """β (N, p) as the network reads it (``system.network_params`` unless the encoding is raw)."""
        if self.param_encoding == "raw":
            return params
        return np.asarray(self.system.network_params(params, self.param_encoding), dtype=np.float64)

    def _features(
        self,
        states: np.ndarray,
        sin_x: np.ndarray,
        cos_x: np.ndarray,
        tau: np.ndarray,
        params: np.ndarray,
        encoded: np.ndarray | None = None,
    ) -> np.ndarray:
        """F = [x, sin x, cos x, τ, β] in the network's dtype, shape (N, 3n + 1 + p) (β as the network
        reads it: ``encoded`` where the caller has it, else :meth:`encode_params`)."""
        params = self.encode_params(params) if encoded is None else encoded
        return np.concatenate([states, sin_x, cos_x, tau[:, None], params], axis=1, dtype=self.dtype)

    def _inputs(self, states: Any, tau: Any, params: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """float64 arrays (no copy when already float64); τ may be a scalar, β may be one (p,) row."""
        states = np.asarray(states, dtype=np.float64)
        tau = np.asarray(tau, dtype=np.float64)
        params = np.asarray(params, dtype=np.float64)
        if tau.ndim == 0:
            tau = np.repeat(tau, states.shape[0])  # np.full costs ~4 µs, a third of a one-state query
        if params.ndim == 1:
            params = np.repeat(params[None], states.shape[0], axis=0)
        return states, tau, params

    def value(self, states: Any, tau: Any, params: Any, encoded_params: np.ndarray | None = None) -> np.ndarray:
        """V(x, τ; β) for states (N, n), tau (N,) or scalar, params (N, p) or (p,): shape (N,).
        ``encoded_params``: :meth:`encode_params` of these params (N, ·), where the caller keeps it
        (the small-batch pass then skips the encoding; the others recompute it, to the same bits)."""
        states, tau, params = self._inputs(states, tau, params)
        if self.terminal is not None:
            return self._marched(states, tau, params, gradient=False)
        if len(states) < self._threaded_batch:  # OpenBLAS runs this size on one thread anyway
            return self._value(states, tau, params, encoded_params)
        with self._blas_limit:
            if len(states) <= VALUE_CHUNK or not self._uniform_width:
                return self._value(states, tau, params, encoded_params)
            value = np.empty(len(states))
            run_in_chunks(
                len(states),
                VALUE_CHUNK,
                lambda begin, end: self._chunk_value(states, tau, params, begin, end, value),
            )
            return value

    def _value(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray, encoded: np.ndarray | None = None
    ) -> np.ndarray:
        # the small-batch pass (the filter's per-step query): plain operations, no buffers. The
        # chunk pass below folds the biases into the matmuls, which changes V in its last float32
        # bits; this pass adds them apart, so the per-step decisions replay bit for bit
        # (tests/test_filter_decisions.py)
        return self.system.terminal_value(states, params) + tau * self._correction(states, tau, params, encoded)

    def _correction(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray, encoded: np.ndarray | None = None
    ) -> np.ndarray:
        """The network's output h_L @ a + c (s / T folded into a and c), by the small-batch pass.

        A batch of :data:`MEMO_ROWS` or more keeps its layers' pre-activations (each thread its last
        :data:`MEMO_ENTRIES` such passes), so that a gradient query of the same inputs next (a
        worst-case opponent's ∇V at the states a filter has just checked) needs only the backward
        pass: :meth:`_correction_and_gradient`."""
        features = self._features(states, np.sin(states), np.cos(states), tau, params, encoded)
        z = features @ self.first_weight + self.first_bias
        keep = len(states) >= MEMO_ROWS
        layers = [z] if keep else None
        h = np.sin(z)
        for weight, bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
            z = h @ weight + bias
            if keep:
                layers.append(z)
            h = np.sin(z)
        correction = h @ self.output_weight + self.output_bias
        if keep:
            entries = self._memo_entries()
            entries.append(((states.copy(), tau.copy(), params.copy()), layers, correction))
            del entries[:-MEMO_ENTRIES]
        return correction

    def _memo_entries(self) -> list[tuple[tuple[np.ndarray, ...], list[np.ndarray], np.ndarray]]:
        """This thread's last value passes (inputs, pre-activations, output), oldest first."""
        entries = getattr(self._forward_memo, "entries", None)
        if entries is None:
            entries = self._forward_memo.entries = []
        return entries

    def _remembered_forward(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> tuple[list[np.ndarray], np.ndarray] | None:
        """(pre-activations, output) of one of this thread's last value passes whose inputs equal
        these (the same bits, so the same forward), else None. Each is used once."""
        if len(states) < MEMO_ROWS:
            return None
        entries = self._memo_entries()
        given = (states, tau, params)
        for index, (inputs, layers, correction) in enumerate(entries):
            if all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(inputs, given, strict=True)):
                del entries[index]
                return layers, correction
        return None

    def value_and_gradient(self, states: Any, tau: Any, params: Any) -> tuple[np.ndarray, np.ndarray]:
        """V (N,) and ∂V/∂x (N, n) in physical units, from one forward and one backward pass.

        ∂V/∂x = ∇l + τ · ∂NN/∂x, the second term by backpropagation (g ← (g · ω0 cos z) @ W per
        layer; ω0 is folded into the stored weights) and through the encoding (affine scale,
        d sin x = cos x dx, d cos x = −sin x dx). ∇l comes from the system's
        ``target_gradient(state, params)`` where it had one at construction, else from
        :meth:`target_and_gradient`.
        """
        states, tau, params = self._inputs(states, tau, params)
        if self.terminal is not None:
            return self._marched(states, tau, params, gradient=True)
        if len(states) < self._threaded_batch:
            return self._value_and_gradient(states, tau, params)
        with self._blas_limit:
            if len(states) <= GRADIENT_CHUNK or not self._uniform_width:
                return self._value_and_gradient(states, tau, params)
            value, gradient = np.empty(len(states)), np.empty(states.shape)
            run_in_chunks(
                len(states),
                GRADIENT_CHUNK,
                lambda begin, end: self._chunk_value_and_gradient(states, tau, params, begin, end, value, gradient),
            )
            return value, gradient

    # ----- the large-batch path: one chunk in one thread's buffers ---------------------------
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

    def _value_and_gradient(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        correction, network_gradient = self._correction_and_gradient(states, tau, params)
        target, target_gradient = self._target_with_gradient(states, params)
        network_gradient += target_gradient
        return target + tau * correction, network_gradient

    def _correction_and_gradient(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The network output h_L @ a + c and τ · ∂(that)/∂x, by the small-batch pass (the forward
        half from :meth:`_correction`'s memo where it has just seen these inputs)."""
        sin_x, cos_x = np.sin(states), np.cos(states)
        remembered = self._remembered_forward(states, tau, params)
        if remembered is not None:
            layers, correction = remembered
            derivatives = [np.cos(z) for z in layers]
        else:
            z = self._features(states, sin_x, cos_x, tau, params) @ self.first_weight
            z += self.first_bias
            derivatives = [np.cos(z)]
            h = np.sin(z)
            for weight, bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
                z = h @ weight
                z += bias
                derivatives.append(np.cos(z))
                h = np.sin(z)
            correction = h @ self.output_weight + self.output_bias
        # backward: g is ∂(correction)/∂z of the current layer, (N, H)
        g = derivatives[-1] * self.output_weight
        for weight_t, derivative in zip(reversed(self.hidden_weights_t), reversed(derivatives[:-1]), strict=True):
            g = g @ weight_t
            g *= derivative
        raw = g @ self.first_weight_state_t  # (N, 3n): ∂/∂x, ∂/∂(sin x), ∂/∂(cos x)
        n = self.state_dim
        network_gradient = raw[:, :n] + raw[:, n : 2 * n] * cos_x - raw[:, 2 * n :] * sin_x
        network_gradient *= tau[:, None]
        return correction, network_gradient

    # ----- time-marching: after a terminal model -------------------------------------------
    def _marched(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray, gradient: bool
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """V (and ∂V/∂x) after the terminal model: its V1(x, min(τ, T1)) (the answer up to T1, the
        boundary value beyond), plus max(τ − T1, 0) · the network's output where τ > T1."""
        seam = self.terminal_horizon
        inner = np.minimum(tau, seam)
        if gradient:
            value, value_gradient = self.terminal.value_and_gradient(states, inner, params)
        else:
            value = self.terminal.value(states, inner, params)
        late = np.flatnonzero(tau > seam)
        if len(late):
            every = len(late) == len(tau)
            x, p = (states, params) if every else (states[late], params[late])
            local = tau[late] - seam
            if gradient:
                correction, network_gradient = self._corrections(x, local, p, gradient=True)
                value_gradient[late] += network_gradient
            else:
                correction = self._corrections(x, local, p, gradient=False)
            value[late] += local * correction
        return (value, value_gradient) if gradient else value

    def _corrections(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray, gradient: bool
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """The network output (and τ · its ∂/∂x) at a batch, in chunks over threads where it is large."""
        small = self._correction_and_gradient if gradient else self._correction
        if len(states) < self._threaded_batch:
            return small(states, tau, params)
        chunk = GRADIENT_CHUNK if gradient else VALUE_CHUNK
        with self._blas_limit:
            if len(states) <= chunk or not self._uniform_width:
                return small(states, tau, params)
            correction = np.empty(len(states))
            network_gradient = np.empty(states.shape) if gradient else None

            def work(begin: int, end: int) -> None:
                x, t, p = states[begin:end], tau[begin:end], params[begin:end]
                if gradient:
                    correction[begin:end], network_gradient[begin:end] = self._chunk_correction_and_gradient(x, t, p)
                else:
                    buffers = self._buffers(VALUE_CHUNK, gradient=False)
                    features, _ = self._fill_features(buffers, x, t, p)
                    correction[begin:end] = self._chunk_forward(buffers, features, end - begin) @ self._output_ext

            run_in_chunks(len(states), chunk, work)
            return (correction, network_gradient) if gradient else correction

    def _target_with_gradient(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """l and ∇l: the system's ``target_gradient`` where it had one at construction, else
        :meth:`target_and_gradient` (central differences)."""
        if self._target_gradient is None:
            return self.target_and_gradient(states, params)
        gradient = np.asarray(self._target_gradient(states, params), dtype=np.float64)
        return self.system.terminal_value(states, params), gradient

    def target_and_gradient(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """l (N,) and ∇l (N, n) by central differences in float64, in one batched target call.

        The point and its 2n perturbed copies (step 1e-6 of each state's range) are stacked into
        one (2n + 1, N, n) array. Truncation and rounding errors are ~1e-9 relative away from
        kinks. Within one step of a kink of l (a max/min/abs: the min over pairs of the
        three-vehicle target, the rocket's max of two pad distances, the apex of a distance cone)
        the result blends the two sides' slopes, exactly their average on the kink, where autograd
        returns the active side's (torch too averages on an exact tie of a max/min). Points that
        close to a kink are a ~1e-6 fraction of random ones.
        """
        # (2n + 1, N, n): the point, then +h_i e_i, then −h_i e_i (the same numbers either way). For
        # many states, copies plus one column each: a broadcast add of the (2n + 1, 1, n) offsets
        # runs an inner loop of n elements, ~10× slower on a 1,024-state chunk
        n = self.state_dim
        if len(states) <= 64:
            shifted = states[None] + self._fd_offsets
        else:
            shifted = np.repeat(states[None], 2 * n + 1, axis=0)
            for i in range(n):
                shifted[1 + i, :, i] += self._fd_offsets[1 + i, 0, i]
                shifted[1 + n + i, :, i] += self._fd_offsets[1 + n + i, 0, i]
        # np.repeat, not broadcast_to: a real (2n + 1, N, p) array, and ~2 µs cheaper per call
        repeated = np.repeat(params[None], shifted.shape[0], axis=0)
        values = np.asarray(self.system.terminal_value(shifted, repeated), np.float64)
        gradient = (values[1 : n + 1] - values[n + 1 :]) * self._fd_inverse_width  # (n, N)
        return values[0], gradient.T

    def __repr__(self) -> str:
        widths = [self.first_weight.shape[1]] + [w.shape[1] for w in self.hidden_weights]
        return f"NumpyValueNetwork(system={self.system.name!r}, widths={widths})"
