"""The parameter-conditioned value network V(x, τ; β) (DeepReach with an exact boundary condition)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from safe_envs.systems import ControlAffineSystem

# how a network reads β: "raw" (as given) or one of the system's encodings (``system.network_encodings``,
# "system" in every system: ``system.network_params(β)``), which the system checks
# what a stored network description without the field means: models from before it read β as given
DEFAULT_PARAM_ENCODING = "raw"


def check_param_encoding(system: ControlAffineSystem, encoding: str) -> None:
    """Raise ValueError unless a network of ``system`` can read β as ``encoding``: "raw", or one
    the system names (the system's own check words the error)."""
    if encoding != "raw":
        system.check_network_encoding(encoding)


def _check_terminal(system: ControlAffineSystem, terminal: ValueNetwork) -> float:
    """T1, the horizon of a terminal model for a network of ``system``; ValueError unless it is a
    network of the same scenario with a horizon in (0, T)."""
    if not isinstance(terminal, ValueNetwork):
        raise ValueError(f"terminal model must be a ValueNetwork, got {type(terminal).__name__}")
    if terminal.system.name != system.name:
        raise ValueError(f"terminal model is of {terminal.system.name!r}, the network of {system.name!r}")
    seam, horizon = float(terminal.system.horizon), float(system.horizon)
    if not 0 < seam < horizon:
        raise ValueError(
            f"terminal model's horizon {seam} s must lie strictly between 0 and the network's {horizon} s "
            "(the terminal covers [0, T1], the network the rest)"
        )
    return seam


class _FrozenTerminal(torch.autograd.Function):
    """V1(x, T1; β) of a frozen terminal model, differentiable in x to first order.

    The forward pass takes V1 and ∇ₓV1 from V1's graph-free pass; the backward pass returns
    g · ∇ₓV1, a constant. The HJI loss differentiates ∇ₓV only with respect to the trained
    network's weights, and ∇ₓV1 does not depend on them, so V1's second derivatives are not needed.
    """

    @staticmethod
    def forward(ctx, state: torch.Tensor, params: torch.Tensor, terminal: ValueNetwork) -> torch.Tensor:  # noqa: ANN001
        seam = torch.full((state.shape[0],), terminal.system.horizon, dtype=state.dtype, device=state.device)
        value, gradient = terminal.value_and_state_gradient(state.detach(), seam, params.detach())
        ctx.save_for_backward(gradient)
        return value

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):  # noqa: ANN001, ANN205
        (gradient,) = ctx.saved_tensors
        return grad_output[:, None] * gradient, None, None


class SineLayer(nn.Module):
    """Linear layer followed by sin(ω0 ·), with SIREN initialisation (Sitzmann et al., 2020)."""

    def __init__(self, in_features: int, out_features: int, omega0: float, first: bool):
        super().__init__()
        self.omega0 = omega0
        self.linear = nn.Linear(in_features, out_features)
        bound = 1 / in_features if first else math.sqrt(6 / in_features) / omega0
        with torch.no_grad():
            self.linear.weight.uniform_(-bound, bound)
            self.linear.bias.uniform_(-1 / math.sqrt(in_features), 1 / math.sqrt(in_features))

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        # sin(ω0 (W x + b)) as one fused multiply-add
        return torch.sin(
            torch.addmm(self.linear.bias, inputs, self.linear.weight.t(), beta=self.omega0, alpha=self.omega0)
        )


class ValueNetwork(nn.Module):
    """V(x, τ; β) = l(x; β) + (τ / T) · s · NN(encode(x, τ, β)) (max(l, g) in place of l for reach-avoid).

    The exact boundary condition makes V(x, 0; β) = l(x; β) hold by construction, so training
    needs only the HJI residual and no pretraining on the terminal condition. Inputs are
    normalised to [−1, 1] from the system's bounds; periodic coordinates enter as (sin, cos) so
    that V is periodic in them.

    Time-marching (``terminal``, a trained network V1 of the same system with a shorter horizon
    T1): V is V1 up to T1 and continues it beyond, with V1(x, T1; β) in place of l,

        V(x, τ; β) = V1(x, min(τ, T1); β) + (max(τ − T1, 0) / (T − T1)) · s · NN(encode(x, τ − T1, β)),

    so V(x, T1) = V1(x, T1) exactly and the network learns only the next T − T1 seconds (the
    dynamic-programming principle in time). V1 is frozen: its weights are not this network's.
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        hidden_width: int = 256,
        hidden_layers: int = 3,
        omega0: float = 30.0,
        value_scale: float = 1.0,
        param_encoding: str = "raw",
        relative_inputs: bool = False,
        terminal: ValueNetwork | None = None,
    ):
        super().__init__()
        check_param_encoding(system, param_encoding)
        # time-marching: V continues a frozen terminal model V1 of horizon T1 < T (see the class docstring)
        self.terminal_horizon = 0.0 if terminal is None else _check_terminal(system, terminal)
        #: the span of τ this network's own correction covers: T, or T − T1 after a terminal model
        self.local_horizon = float(system.horizon) - self.terminal_horizon
        # a plain attribute, not a submodule: V1's weights are not this network's (its state_dict,
        # optimiser and checkpoint hold V2's alone); :meth:`_apply` moves it with this network
        object.__setattr__(self, "terminal", terminal)  # nn.Module's __setattr__ would register it
        if terminal is not None:
            terminal.eval()
            for parameter in terminal.parameters():
                parameter.requires_grad_(False)
        self.param_encoding = param_encoding
        self.system = system
        self.hidden_width = int(hidden_width)
        self.hidden_layers = int(hidden_layers)
        self.omega0 = float(omega0)
        self.value_scale = float(value_scale)
        periodic = [i for i in range(system.state_dim) if i in system.periodic_dims]
        linear = [i for i in range(system.state_dim) if i not in system.periodic_dims]
        self.register_buffer("periodic_index", torch.tensor(periodic, dtype=torch.long), persistent=False)
        self.register_buffer("linear_index", torch.tensor(linear, dtype=torch.long), persistent=False)
        # raw features [linear states, sin, cos, τ, β] map to [−1, 1] by one affine map: scale · f + shift
        # (β as the network reads it: with a system encoding, system.network_params(β, encoding),
        # whose length may differ from β's)
        beta_bounds = np.asarray(
            system.beta_bounds if param_encoding == "raw" else system.network_param_bounds_for(param_encoding),
            dtype=float,
        ).reshape(-1, 2)
        self.input_dim = system.state_dim + len(periodic) + 1 + len(beta_bounds)
        low = [system.state_low[i] for i in linear] + [-1.0] * 2 * len(periodic) + [0.0, *beta_bounds[:, 0]]
        high = [system.state_high[i] for i in linear] + [1.0] * 2 * len(periodic)
        high += [self.local_horizon, *beta_bounds[:, 1]]
        low_t, high_t = torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)
        self.register_buffer("feature_scale", 2 / (high_t - low_t), persistent=False)
        self.register_buffer("feature_shift", -1 - 2 * low_t / (high_t - low_t), persistent=False)
        self.relative_inputs = bool(relative_inputs)
        if self.relative_inputs:
            mixing, offset = self._relative_mixing(system, len(linear), len(periodic), beta_bounds)
            self.register_buffer("input_mixing", mixing, persistent=False)
            self.register_buffer("input_offset", offset, persistent=False)
        widths = [self.input_dim] + [hidden_width] * hidden_layers
        self.layers = nn.Sequential(
            *[SineLayer(widths[i], widths[i + 1], omega0, first=i == 0) for i in range(hidden_layers)]
        )
        self.output = nn.Linear(hidden_width, 1)
        with torch.no_grad():
            bound = math.sqrt(6 / hidden_width) / omega0
            self.output.weight.uniform_(-bound, bound)
            self.output.bias.zero_()

    def _relative_mixing(
        self, system: ControlAffineSystem, n_linear: int, n_periodic: int, beta_bounds: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(M, m0) with M f + m0 = the features with each state of ``system.state_origins`` measured
        from its parameter (x_i − β_j, centred, at x_i's scale) in place of x_i.

        Why: the human's tube is a disc around β = p_H that grows; read from p_H it always sits
        at the origin, so the first layer need not learn to cancel p against p_H. The map is
        linear in the features, so it folds exactly into the first layer (:meth:`folded`).
        """
        pairs = dict(system.state_origins)
        linear = [i for i in range(system.state_dim) if i not in system.periodic_dims]
        if not pairs or not set(pairs) <= set(linear):
            raise ValueError(
                f"relative_inputs needs the system to name non-periodic states measured from a parameter "
                f"(state_origins); {system.name} names {system.state_origins!r}"
            )
        scale, shift = self.feature_scale.double(), self.feature_shift.double()
        mixing = torch.eye(self.input_dim, dtype=torch.float64)
        offset = torch.zeros(self.input_dim, dtype=torch.float64)
        first_param = n_linear + 2 * n_periodic + 1
        for state_index, param_index in pairs.items():
            i, j = linear.index(state_index), first_param + param_index
            # x − β spans [x_low − β_high, x_high − β_low]: centre it, at x's own scale, so the first
            # layer resolves it as finely as x (features up to ±2 at the far corners; the tube is near 0)
            low = system.state_low[state_index] - beta_bounds[param_index, 1]
            high = system.state_high[state_index] - beta_bounds[param_index, 0]
            middle = (low + high) / 2
            # with f_i = s_i x + c_i and f_j = s_j β + c_j, the new feature s_i (x − β − middle) is
            # f_i − (s_i / s_j) f_j + (s_i c_j / s_j − c_i − s_i middle)
            mixing[i, j] = -scale[i] / scale[j]
            offset[i] = scale[i] * shift[j] / scale[j] - shift[i] - scale[i] * middle
        return mixing.float(), offset.float()

    def folded(self) -> ValueNetwork:
        """This network with its relative-input map folded into the first layer: the same V, read
        by the plain encoding (what is saved, and what every inference path expects)."""
        plain = ValueNetwork(
            self.system,
            self.hidden_width,
            self.hidden_layers,
            self.omega0,
            self.value_scale,
            self.param_encoding,
            terminal=self.terminal,
        ).to(self.feature_scale.device)
        plain.load_state_dict(self.state_dict())
        if self.relative_inputs:
            first = plain.layers[0].linear
            with torch.no_grad():
                weight = self.layers[0].linear.weight.double()
                first.bias.copy_(self.layers[0].linear.bias.double() + weight @ self.input_offset.double())
                first.weight.copy_(weight @ self.input_mixing.double())
        return plain

    def load_folded(self, plain: ValueNetwork) -> None:
        """Take the weights of a saved (folded, plain-encoding) network of the same shape, undoing the
        fold where this network reads relative inputs, so that it computes the same V (to start a
        run from a saved model)."""
        self.load_state_dict(plain.state_dict())
        if self.relative_inputs:
            first = self.layers[0].linear
            with torch.no_grad():
                weight = plain.layers[0].linear.weight.double() @ torch.linalg.inv(self.input_mixing.double())
                first.weight.copy_(weight)
                first.bias.copy_(plain.layers[0].linear.bias.double() - weight @ self.input_offset.double())

    def widened(self, hidden_width: int) -> ValueNetwork:
        """A plain (folded) copy of this network with ``hidden_width`` ≥ its own units per hidden
        layer that computes the same V: every new unit keeps the fresh network's SIREN
        initialisation for its incoming weights and gets zero outgoing weights, so it adds nothing
        until training moves it.

        Why: to test whether capacity limits a trained model, grow it and fine-tune from where it
        stands rather than train a wider network from scratch (hours on a CPU).
        """
        width = int(hidden_width)
        if width < self.hidden_width:
            raise ValueError(f"widened: hidden_width {width} is below the network's {self.hidden_width}")
        source, old = self.folded(), self.hidden_width
        wide = ValueNetwork(
            self.system,
            width,
            self.hidden_layers,
            self.omega0,
            self.value_scale,
            self.param_encoding,
            terminal=self.terminal,
        )
        wide = wide.to(self.feature_scale.device)
        with torch.no_grad():
            for big, small in zip(wide.layers, source.layers, strict=True):
                kept_inputs = small.linear.in_features
                big.linear.weight[:old, :kept_inputs] = small.linear.weight
                big.linear.weight[:old, kept_inputs:] = 0.0  # the old units do not hear the new ones
                big.linear.bias[:old] = small.linear.bias
            wide.output.weight.zero_()
            wide.output.weight[:, :old] = source.output.weight
            wide.output.bias.copy_(source.output.bias)
        return wide

    def network_params(self, params: torch.Tensor) -> torch.Tensor:
        """β as the first layer reads it: as given, or the system's features of it."""
        return params if self.param_encoding == "raw" else self.system.network_params(params, self.param_encoding)

    def encode(self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Network input features, each in about [−1, 1]."""
        params = self.network_params(params)
        angles = state.index_select(1, self.periodic_index)
        raw = torch.cat(
            [state.index_select(1, self.linear_index), torch.sin(angles), torch.cos(angles), tau[:, None], params],
            dim=1,
        )
        features = torch.addcmul(self.feature_shift, raw, self.feature_scale)
        if self.relative_inputs:
            features = torch.addmm(self.input_offset, features, self.input_mixing.t())
        return features

    def forward(self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """V at (state (N, n), tau (N,), params (N, p)), shape (N,)."""
        if self.terminal is not None:
            return self._marched_forward(state, tau, params)
        correction = self.output(self.layers(self.encode(state, tau, params)))[:, 0]
        weight = tau * (self.value_scale / self.system.horizon)
        return torch.addcmul(self.system.terminal_value(state, params), weight, correction)

    def _marched_forward(self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """V after a terminal model: V1(x, min(τ, T1)) + (max(τ − T1, 0) / (T − T1)) · s · NN.

        Where every τ lies beyond T1 and autograd records (training), V1(x, T1) enters through
        :class:`_FrozenTerminal`: its value and ∇ₓ from V1's graph-free pass, so that the HJI
        loss's double backward does not run through V1's layers.
        """
        seam = self.terminal_horizon
        local = (tau - seam).clamp(min=0.0)
        if torch.is_grad_enabled() and bool((tau > seam).all()):
            base = _FrozenTerminal.apply(state, params, self.terminal)
        else:
            base = self.terminal(state, tau.clamp(max=seam), params)
        correction = self.output(self.layers(self.encode(state, local, params)))[:, 0]
        return torch.addcmul(base, local * (self.value_scale / self.local_horizon), correction)

    def _apply(self, fn, *args, **kwargs):  # noqa: ANN001, ANN202 (torch's signature)
        """Move (``.to``, ``.double``) the terminal model with this network: it is not a submodule."""
        super()._apply(fn, *args, **kwargs)
        if getattr(self, "terminal", None) is not None:
            self.terminal._apply(fn, *args, **kwargs)
        return self

    def value_and_state_gradient(
        self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor, chunk: int = 2_048
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """V (N,) and ∂V/∂x (N, n) for inference, about twice as fast as autograd through :meth:`forward`.

        Why: autograd records every layer, allocates each activation afresh (page faults on every
        1 MB tensor) and replays the graph with generic kernels. Here the SIREN core runs on
        folded weights (ω0 W, ω0 b) in chunks of ``chunk`` states through buffers reused from one
        chunk to the next, is backpropagated by hand (g ← (g · cos z) · ω0 W per layer, the
        cosines kept from the forward pass), and the encoding's chain rule is written out. Only
        ∇l comes from autograd, through the target alone, so any system's l (and reach-avoid's
        max(l, g)) stays exact. No graph is kept: not for training.
        """
        count, width = state.shape[0], self.hidden_width
        size = min(chunk, count)
        new = lambda *shape: torch.empty(*shape, dtype=state.dtype, device=state.device)  # noqa: E731
        corrections, feature_gradients = new(count), new(count, self.input_dim)
        # the working set stays small (cache-resident for the chunk): each layer's sines overwrite
        # its pre-activations in one of two alternating buffers, which the backward pass reuses
        # once the output has read the last layer; only the cosines are kept per layer
        scratch = [new(size, width), new(size, width)]
        cosines = [new(size, width) for _ in self.layers]
        if self.terminal is None:
            with torch.inference_mode(False), torch.enable_grad():  # callable under inference_mode too
                leaf = state.clone().requires_grad_(True)
                target = self.system.terminal_value(leaf, params)
                (target_gradient,) = torch.autograd.grad(target.sum(), leaf)
        else:  # V1 at min(τ, T1): the answer up to T1, the boundary value beyond
            seam = self.terminal_horizon
            target, target_gradient = self.terminal.value_and_state_gradient(state, tau.clamp(max=seam), params, chunk)
            tau = (tau - seam).clamp(min=0.0)
        with torch.no_grad():
            weights = [layer.linear.weight * layer.omega0 for layer in self.layers]
            weights_t = [weight.t().contiguous() for weight in weights]
            biases = [layer.linear.bias * layer.omega0 for layer in self.layers]
            output_weight, output_bias = self.output.weight[0], self.output.bias
            # the backward pass starts from cos(z_last) · w_out: folded into the last layer's
            # weights, (cos z ⊙ w) W = cos z · (diag(w) W), so no chunk pays that product
            last_backward = output_weight[:, None] * weights[-1]
            # the first layer's bias rides in the matmul on a column of ones (its K is only the
            # input width, where addmm's separate bias pass costs as much as the product)
            features = self.encode(state, tau, params)
            features = torch.cat([features, torch.ones_like(features[:, :1])], dim=1)
            first = torch.cat([weights_t[0], biases[0][None, :]], dim=0)

            def buffers(rows: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
                return [b[:rows] for b in scratch], [c[:rows] for c in cosines]

            full, last = buffers(size), len(self.layers) - 1
            for begin in range(0, count, chunk):
                end = min(begin + chunk, count)
                work, cos = full if end - begin == size else buffers(end - begin)
                h = torch.mm(features[begin:end], first, out=work[0])
                for k in range(len(self.layers)):
                    if k:
                        h = torch.addmm(biases[k], h, weights_t[k], out=work[k % 2])
                    torch.cos(h, out=cos[k])
                    h.sin_()
                torch.addmv(output_bias, h, output_weight, out=corrections[begin:end])
                g = cos[last]
                for k in range(last, 0, -1):
                    out = work[k % 2]  # never the buffer g is read from (g: a cosine, then the other one)
                    torch.mm(g, last_backward if k == last else weights[k], out=out).mul_(cos[k - 1])
                    g = out
                torch.mm(g, last_backward if last == 0 else weights[0], out=feature_gradients[begin:end])
            gradient = self._state_gradient(state, feature_gradients)
            weight = tau * (self.value_scale / self.local_horizon)
            values = torch.addcmul(target.detach(), weight, corrections)
            gradient = torch.addcmul(target_gradient, gradient, weight[:, None])
        return values, gradient

    def _state_gradient(self, state: torch.Tensor, feature_gradients: torch.Tensor) -> torch.Tensor:
        """∂/∂x (N, n) from ∂/∂(features) (N, input_dim) by the encoding's chain rule, for
        :meth:`value_and_state_gradient` (overwrites ``feature_gradients`` where it can)."""
        if self.relative_inputs:  # features = M f + m0
            feature_gradients = feature_gradients @ self.input_mixing
        # f = shift + scale · [x_linear, sin x_p, cos x_p, τ, β]
        raw = feature_gradients.mul_(self.feature_scale)
        n_linear, n_periodic = len(self.linear_index), len(self.periodic_index)
        gradient = torch.empty_like(state)
        gradient[:, self.linear_index] = raw[:, :n_linear]
        if n_periodic:
            angles = state[:, self.periodic_index]
            sine_part = raw[:, n_linear : n_linear + n_periodic]
            cosine_part = raw[:, n_linear + n_periodic : n_linear + 2 * n_periodic]
            gradient[:, self.periodic_index] = sine_part * torch.cos(angles) - cosine_part * torch.sin(angles)
        return gradient
