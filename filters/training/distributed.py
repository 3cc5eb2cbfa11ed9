"""Data-parallel training under ``torchrun``: this process's rank, and the collectives a step needs.

``torchrun --standalone --nproc_per_node=K train_filter.py …`` starts K processes with ``RANK``,
``WORLD_SIZE`` and ``LOCAL_RANK`` set; :func:`join_process_group` reads them and joins the process
group (gloo on the CPU, nccl on GPUs, one GPU per rank). A process without them, or with a world
of one, is a plain run: :class:`Replicas` then runs no collective, so it trains exactly as it
would without torchrun, bit for bit.

Each rank draws its own share of the global batch from its own random stream
(:func:`rank_seed`), computes the loss and its gradients on that share, and the gradients are
summed across ranks weighted by each rank's share (:meth:`Replicas.average_gradients`): the step
is the step of one process on the union of the ranks' samples. The gradients are averaged by
hand, one ``all_reduce`` of the flattened ``p.grad`` after ``loss.backward()``, not by wrapping
the network in ``DistributedDataParallel``: the loss differentiates V with respect to its inputs
(``create_graph=True``), a double backward that DDP documents as unsupported. Tried on the Air3D
network (torch 2.13, gloo, two ranks), DDP's default mode happened to give the same gradients,
but ``static_graph=True`` gave gradients 135 % off without an error; a bare ``all_reduce`` after
backward has no such mode to get wrong, weights uneven shares, and keeps the network's own
interface (``network.system``) for the loss. With networks this small there is no overlap of
communication and backward to lose.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

# the variables torchrun sets in every process it starts
RANK_VARIABLES = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


def rank_seed(seed: int, rank: int, world_size: int) -> int:
    """The seed of rank ``rank``'s sampler: ``seed`` itself in a world of one (so that a plain run
    and a one-process torchrun draw what they always drew), else a stream of its own for each
    (seed, rank), drawn by numpy's SeedSequence."""
    if world_size == 1:
        return seed
    return int(np.random.SeedSequence([seed % 2**64, rank]).generate_state(1, np.uint64)[0])


@dataclass(frozen=True)
class Replicas:
    """This process's place among the data-parallel ranks of a run: rank, world size, backend.

    The default is a world of one (a plain run), where every collective returns its input untouched.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""  # "gloo" or "nccl" in a process group; "" for a plain run

    @property
    def distributed(self) -> bool:
        """Whether there are other ranks to agree with."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Whether this rank writes the run's files (checkpoint, log, model): rank 0 only."""
        return self.rank == 0

    def device(self, name: str) -> torch.device:
        """The torch device ``name`` ("cpu", "cuda") means on this rank: its own GPU under nccl."""
        if self.backend == "nccl" and torch.device(name).type == "cuda":
            return torch.device("cuda", self.local_rank)
        return torch.device(name)

    # ----- collectives (each a no-op in a world of one) -------------------------------------
    def _to_wire(self, tensor: torch.Tensor) -> torch.Tensor:
        """``tensor`` on the device the backend communicates from (nccl: this rank's GPU)."""
        return tensor.to(self.device("cuda")) if self.backend == "nccl" else tensor.cpu()

    def weighted_sum(self, value: torch.Tensor, share: float) -> torch.Tensor:
        """Σ over ranks of ``share · value`` (every rank gets the same): with ``share`` the rank's
        fraction of the batch, the batch mean of a per-rank mean, such as the loss."""
        if not self.distributed:
            return value
        total = self._to_wire(value.detach() * share)
        dist.all_reduce(total)
        return total.to(value.device)

    def average_gradients(self, parameters: Iterable[torch.nn.Parameter], share: float) -> None:
        """Replace every ``p.grad`` by Σ over ranks of ``share · p.grad``: the gradient of the batch
        mean, identical on every rank, in one ``all_reduce`` of the flattened gradients."""
        if not self.distributed:
            return
        parameters = list(parameters)
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in parameters]
        flat = self._to_wire(torch.cat([g.reshape(-1) for g in grads]) * share)
        dist.all_reduce(flat)
        offset = 0
        for parameter, grad in zip(parameters, grads, strict=True):
            parameter.grad = flat[offset : offset + grad.numel()].view_as(grad).to(grad.device).clone()
            offset += grad.numel()

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` holds on any rank (so that all ranks take a clock-driven decision together)."""
        if not self.distributed:
            return flag
        vote = self._to_wire(torch.tensor([int(flag)], dtype=torch.int32))
        dist.all_reduce(vote, op=dist.ReduceOp.MAX)
        return bool(vote.item())

    def all_gather_rows(self, rows: torch.Tensor, size: int, fill: float) -> torch.Tensor:
        """Every rank's ``rows`` (at most ``size`` of them, padded to ``size`` with ``fill``), stacked
        in rank order: the same (world_size · size, columns) tensor on every rank."""
        if not self.distributed:
            return rows
        padded = torch.full((size, rows.shape[1]), fill, dtype=rows.dtype, device=rows.device)
        padded[: len(rows)] = rows
        padded = self._to_wire(padded)
        gathered = [torch.empty_like(padded) for _ in range(self.world_size)]
        dist.all_gather(gathered, padded)
        return torch.cat(gathered).to(rows.device)

    def all_gather_states(self, state: torch.Tensor) -> list[torch.Tensor]:
        """Every rank's random-generator ``state`` (byte tensors of one size), on the CPU, in rank order."""
        if not self.distributed:
            return [state]
        local = self._to_wire(state)
        gathered = [torch.empty_like(local) for _ in range(self.world_size)]
        dist.all_gather(gathered, local)
        return [tensor.cpu() for tensor in gathered]

    def broadcast_parameters(self, module: torch.nn.Module) -> None:
        """Give every rank rank 0's weights (the same start, whatever each rank loaded or drew)."""
        if not self.distributed:
            return
        for tensor in module.state_dict().values():
            wire = self._to_wire(tensor)
            dist.broadcast(wire, src=0)
            tensor.copy_(wire)

    def close(self, together: bool = False) -> None:
        """Leave the process group (nothing to do in a world of one). ``together``: after a barrier,
        where every rank gets here on the same path (a finished run), so that no rank tears the group
        down while another still uses it (rank 0 writes the model after the others are done); a rank
        that leaves on an error does not wait for ranks that will never come."""
        if self.distributed and dist.is_initialized():
            if together:
                dist.barrier()
            dist.destroy_process_group()


def join_process_group(device: str) -> Replicas:
    """This process's :class:`Replicas`, read from torchrun's ``RANK``, ``WORLD_SIZE`` and
    ``LOCAL_RANK``: a world of one (no process group) without them or with ``WORLD_SIZE=1``;
    otherwise the process group joined, over gloo for ``device`` "cpu" and nccl for "cuda"."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Replicas()
    missing = [name for name in RANK_VARIABLES if name not in os.environ]
    if missing:
        raise RuntimeError(
            f"WORLD_SIZE={world_size} is set but {missing} are not: start data-parallel training with "
            "torchrun (e.g. torchrun --standalone --nproc_per_node=2 train_filter.py SCENARIO)"
        )
    rank, local_rank = int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"])
    backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, init_method="env://")
    return Replicas(rank=rank, world_size=world_size, local_rank=local_rank, backend=backend)
