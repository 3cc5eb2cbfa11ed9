"""A torch-free copy of a trained ValueNetwork, in numpy: every CPU query of a ValueFunction.

Why: torch runs the tiny (N×128)·(128×128) matmuls of a single filter query on its OpenMP pool,
which costs 2–7 ms instead of 0.3 ms when another process keeps a core busy; its pool splits a
large batch evenly and waits for the slowest thread at every op; and a process forked after the
parent used that pool (gymnasium's async vector envs) can deadlock inside torch. This module
evaluates the same function with numpy, so none of that applies:

    V(x, τ; β) = l(x; β) + (τ / T) · s · NN(encode(x, τ, β))

with the SIREN layers sin(ω0 (W h + b)) and a linear output layer, and its gradient ∂V/∂x by
analytic backpropagation through the layers and the input encoding, plus ∇l
(:mod:`filters.model.target_gradient`).

Like ``ValueNetwork.forward``, the queries take states as they are (no wrapping of periodic
coordinates: the network sees them through sin/cos, and no shipped target depends on them).
The weights are read and folded once, by :mod:`filters.model.numpy_folding`, which imports torch
only inside :meth:`NumpyValueNetwork.from_network`'s call.

This module holds the small-batch passes (the filter's per-step queries, whose value pass a
gradient query of the same inputs reuses: :mod:`filters.model.forward_memo`) and the dispatch.
Each query holds numpy's OpenBLAS at one thread, which has the same weakness from N ≈ 32 on
(:mod:`filters.model.blas_threads`; ``single_thread_blas=False`` leaves it alone). Large batches
are split into chunks that worker threads take one at a time (:mod:`filters.model.chunk_pool`),
each through its own reused buffers (:mod:`filters.model.numpy_chunks`).

At run time this module and those siblings import only numpy, the standard library and each other.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

import numpy as np

from filters.model.blas_threads import numpy_blas_limit
from filters.model.chunk_pool import run_in_chunks
from filters.model.forward_memo import MEMO_ENTRIES, MEMO_ROWS, Entry, ForwardMemo
from filters.model.numpy_chunks import GRADIENT_CHUNK, VALUE_CHUNK, ChunkedPasses
from filters.model.numpy_folding import fold_weights
from filters.model.target_gradient import FD_RELATIVE_STEP, TargetGradient

if TYPE_CHECKING:
    from filters.model.network import ValueNetwork
    from safe_envs.systems import ControlAffineSystem


class NumpyValueNetwork(ChunkedPasses):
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
        self.beta_dim = int(system.beta_dim)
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
        self._target = TargetGradient(system)
        self._prepare_chunks()
        self._forward_memo = ForwardMemo()

    @classmethod
    def from_network(
        cls, network: ValueNetwork, dtype: type[np.floating] = np.float64, single_thread_blas: bool = True
    ) -> NumpyValueNetwork:
        """Copy (and fold, in float64: :func:`~filters.model.numpy_folding.fold_weights`) the weights
        of a torch ValueNetwork once, as numpy arrays, its terminal model's too.

        ``dtype`` is the precision of the network arithmetic. float64 (the default) agrees with
        a float64 torch copy to ~1e-15. float32 matches the torch model's own precision (~1e-6
        on V) and is several times faster from N ≈ 16 on, because numpy's float64 sin/cos are
        scalar libm calls (~15 ns each, 6·H·N per query) while its float32 ones are vectorised.
        Either way the inputs, the encoding, l and ∇l stay float64 and the outputs are float64.
        """
        if network.relative_inputs:  # a training-form network: read it as the plain one it exports
            network = network.folded()
        terminal = None if network.terminal is None else cls.from_network(network.terminal, dtype, single_thread_blas)
        return cls(
            network.system,
            *fold_weights(network),
            dtype,
            single_thread_blas,
            network.param_encoding,
            terminal,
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

    def value(self, states: Any, tau: Any, params: Any, encoded_beta: np.ndarray | None = None) -> np.ndarray:
        """V(x, τ; β) for states (N, n), tau (N,) or scalar, params (N, p) or (p,): shape (N,).
        ``encoded_beta``: :meth:`encode_params` of these params (N, ·), where the caller keeps it
        (the small-batch pass then skips the encoding; the others recompute it, to the same bits)."""
        states, tau, params = self._inputs(states, tau, params)
        if self.terminal is not None:
            return self._marched(states, tau, params, gradient=False)
        if len(states) < self._threaded_batch:  # OpenBLAS runs this size on one thread anyway
            return self._value(states, tau, params, encoded_beta)
        with self._blas_limit:
            if len(states) <= VALUE_CHUNK or not self._uniform_width:
                return self._value(states, tau, params, encoded_beta)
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
        # chunk pass (filters.model.numpy_chunks) folds the biases into the matmuls, which changes V
        # in its last float32 bits; this pass adds them apart, so the per-step decisions replay bit
        # for bit (tests/test_filter_decisions.py)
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
            self._forward_memo.remember(states, tau, params, layers, correction)
        return correction

    def _memo_entries(self) -> list[Entry]:
        """This thread's kept value passes (inputs, pre-activations, output), oldest first."""
        return self._forward_memo.entries()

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
        remembered = self._forward_memo.recall(states, tau, params)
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
        return self._target.value_and_gradient(states, params)

    def target_and_gradient(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """l (N,) and ∇l (N, n) by central differences in float64, in one batched target call
        (:meth:`filters.model.target_gradient.TargetGradient.central_differences`)."""
        return self._target.central_differences(states, params)

    def __repr__(self) -> str:
        widths = [self.first_weight.shape[1]] + [w.shape[1] for w in self.hidden_weights]
        return f"NumpyValueNetwork(system={self.system.name!r}, widths={widths})"


__all__ = [
    "FD_RELATIVE_STEP",
    "GRADIENT_CHUNK",
    "MEMO_ENTRIES",
    "MEMO_ROWS",
    "VALUE_CHUNK",
    "NumpyValueNetwork",
]
