"""The parameter-conditioned value network V(x, τ; β) (DeepReach with an exact boundary condition)."""

from __future__ import annotations

import math

import torch
from torch import nn

from safe_envs.systems import ControlAffineSystem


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
        return torch.sin(self.omega0 * self.linear(inputs))


class ValueNetwork(nn.Module):
    """V(x, τ; β) = l(x; β) + (τ / T) · s · NN(encode(x, τ, β)).

    The exact boundary condition makes V(x, 0; β) = l(x; β) hold by construction, so training
    needs only the HJI residual and no pretraining on the terminal condition. Inputs are
    normalised to [−1, 1] from the system's bounds; periodic coordinates enter as (sin, cos) so
    that V is periodic in them.
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        hidden_width: int = 256,
        hidden_layers: int = 3,
        omega0: float = 30.0,
        value_scale: float = 1.0,
    ):
        super().__init__()
        self.system = system
        self.value_scale = value_scale
        periodic = torch.zeros(system.state_dim, dtype=torch.bool)
        periodic[list(system.periodic_dims)] = True
        self.register_buffer("periodic", periodic, persistent=False)
        self.register_buffer("state_low", torch.tensor(system.state_low, dtype=torch.float32), persistent=False)
        self.register_buffer("state_high", torch.tensor(system.state_high, dtype=torch.float32), persistent=False)
        self.register_buffer("param_low", torch.tensor(system.param_low, dtype=torch.float32), persistent=False)
        self.register_buffer("param_high", torch.tensor(system.param_high, dtype=torch.float32), persistent=False)
        self.input_dim = system.state_dim + int(periodic.sum()) + 1 + system.param_dim
        widths = [self.input_dim] + [hidden_width] * hidden_layers
        self.layers = nn.Sequential(
            *[SineLayer(widths[i], widths[i + 1], omega0, first=i == 0) for i in range(hidden_layers)]
        )
        self.output = nn.Linear(hidden_width, 1)
        with torch.no_grad():
            bound = math.sqrt(6 / hidden_width) / omega0
            self.output.weight.uniform_(-bound, bound)
            self.output.bias.zero_()

    def encode(self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Network input features, each in about [−1, 1]."""
        scaled = 2 * (state - self.state_low) / (self.state_high - self.state_low) - 1
        linear = scaled[:, ~self.periodic]
        angles = state[:, self.periodic]
        time = 2 * tau[:, None] / self.system.horizon - 1
        beta = 2 * (params - self.param_low) / (self.param_high - self.param_low) - 1
        return torch.cat([linear, torch.sin(angles), torch.cos(angles), time, beta], dim=1)

    def forward(self, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """V at (state (N, n), tau (N,), params (N, p)), shape (N,)."""
        correction = self.output(self.layers(self.encode(state, tau, params)))[:, 0]
        return self.system.target(state, params) + (tau / self.system.horizon) * self.value_scale * correction
