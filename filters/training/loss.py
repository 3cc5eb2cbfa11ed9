"""The training loss: the residual of the HJI variational inequality (DeepReach's loss, with β as
virtual states of zero dynamics).

Residual (time-to-go τ):  r = max(∂V/∂τ − H(x, ∇V; β), V − l(x; β)), and for reach-avoid
problems min(r, V − g(x; β)); the loss is mean |r| (or mean r²).
"""

from __future__ import annotations

import torch

from filters.model.network import ValueNetwork


def hji_residual(
    network: ValueNetwork, state: torch.Tensor, tau: torch.Tensor, params: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The variational-inequality residual at a batch of samples, and V there."""
    system = network.system
    state = state.requires_grad_(True)
    tau = tau.requires_grad_(True)
    value = network(state, tau, params)
    grad_state, grad_tau = torch.autograd.grad(value.sum(), (state, tau), create_graph=True)
    hamiltonian = system.hamiltonian(state, grad_state, params)
    residual = torch.maximum(grad_tau - hamiltonian, value - system.target(state, params))
    if system.has_constraint:  # reach-avoid: V never falls below the constraint g
        residual = torch.minimum(residual, value - system.constraint(state, params))
    return residual, value


def residual_loss(residual: torch.Tensor, loss: str) -> torch.Tensor:
    """The batch's loss: the mean of |residual| (``loss`` "l1") or of its square ("l2")."""
    return residual.abs().mean() if loss == "l1" else residual.square().mean()
