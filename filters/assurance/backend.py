"""Where the assurance sweeps run: in this process (``serial``) or as Ray Core tasks (``ray``).

A sweep (the falsifier's starts, a certificate's rollouts, an evaluation's episodes, the grid
solves of a grid-truth benchmark) maps a pure function ``function(vf, shared, chunk)`` over chunks
of start indices or cases, and the answer must not depend on where a chunk ran:

- each chunk's randomness is keyed by its start indices (the callers seed by index, never by
  process or order), and the chunks are the same on every backend, so a chunk computes the
  same bits anywhere (batch sizes change a network's last bits: the chunk size is part of the
  computation, the number of workers is not);
- results come back in chunk order, and whatever is counted (a certificate's N and k) is summed
  in the driver, where ε is computed once;
- only the driver writes files; one progress bar advances as chunks finish.

:class:`RayBackend` starts a local cluster for the run (``address=None``) or connects to one. A
worker runs single-threaded (OMP, torch, numpy's OpenBLAS and jax's XLA at one thread, jax on the
CPU: the cluster's CPUs are the parallelism), imports the plugin modules that register user
scenarios, and loads the model from its files (:class:`ModelFiles`: bytes through the object
store and the SHA-256 of the weights, checked on arrival) rather than from a pickled torch
module; a sweep that needs no model (a grid solve) passes ``vf=None`` and its function gets None.
A chunk whose worker dies is run again by Ray with the same arguments, so with the same indices
(``max_retries``); it is never dropped or replaced. Ray is an optional extra:
``pip install param-reach[cluster]``.

The parts, one job each: :mod:`filters.assurance.serial_backend` (the :class:`Backend` protocol
and :class:`SerialBackend`), :mod:`filters.assurance.ray_backend` (:class:`RayBackend`),
:mod:`filters.assurance.model_files` (:class:`ModelFiles`) and :mod:`filters.assurance.ray_worker`
(what runs on a worker). This module chooses a backend by name or from the command line, and
every name of the parts imports from here too.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator, Sequence

from filters.assurance.model_files import ModelFiles
from filters.assurance.ray_backend import DEFAULT_MAX_RETRIES, RayBackend
from filters.assurance.ray_worker import (
    WORKER_XLA_FLAGS,
    run_chunk_on_worker,
    scenario_module,
    single_threaded_jax_environment,
)
from filters.assurance.serial_backend import Backend, ChunkFunction, SerialBackend

__all__ = [
    "BACKENDS",
    "DEFAULT_MAX_RETRIES",
    "Backend",
    "ChunkFunction",
    "ModelFiles",
    "RayBackend",
    "SerialBackend",
    "WORKER_XLA_FLAGS",
    "add_backend_arguments",
    "backend_from_arguments",
    "make_backend",
    "run_chunk_on_worker",
    "scenario_module",
    "single_threaded_jax_environment",
    "using_backend",
]

BACKENDS = ("serial", "ray")


# ----- choosing a backend ---------------------------------------------------------------------
def make_backend(
    backend: str = "serial", address: str | None = None, num_cpus: int | None = None, plugins: Sequence[str] = ()
) -> SerialBackend | RayBackend:
    """A backend by name (``"serial"`` or ``"ray"``); ``address``, ``num_cpus`` and ``plugins`` are Ray's."""
    if backend == "serial":
        if address is not None or num_cpus is not None:
            raise ValueError("address and num_cpus are options of the ray backend: pass backend='ray'")
        return SerialBackend()
    if backend == "ray":
        return RayBackend(address=address, num_cpus=num_cpus, plugins=plugins)
    raise ValueError(f"backend must be one of {BACKENDS} or a backend object, got {backend!r}")


@contextlib.contextmanager
def using_backend(backend: str | Backend | None = None, address: str | None = None) -> Iterator[Backend]:
    """The backend a call runs on. A backend object is used as it is (its owner closes it); a name
    (None: serial) makes one for this call only, closed after it (a local Ray cluster stops)."""
    if backend is not None and not isinstance(backend, str):
        if not callable(getattr(backend, "map", None)):
            raise TypeError(f"backend must be one of {BACKENDS} or a backend object, got {backend!r}")
        if address is not None:
            raise ValueError("address is an option of a backend by name: a backend object has its own")
        yield backend
        return
    made = make_backend(backend or "serial", address)
    try:
        yield made
    finally:
        made.close()


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend``, ``--address`` and ``--workers``, as every sweeping command takes them."""
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="serial",
        help="where the chunks run: this process, or Ray tasks (pip install 'param-reach[cluster]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: a running cluster ('auto', HOST:6379 or ray://HOST:10001); "
        "default: a local cluster started for this run",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="with --backend ray and no --address: the local cluster's CPUs (default: all of this machine's)",
    )


def backend_from_arguments(
    parser: argparse.ArgumentParser, args: argparse.Namespace, plugins: Sequence[str] = ()
) -> SerialBackend | RayBackend:
    """The backend the parsed ``--backend``/``--address``/``--workers`` name (``plugins``: the
    ``--plugin`` modules, imported on every worker); a parser error for a bad combination."""
    if args.backend == "serial" and (args.address is not None or args.workers is not None):
        parser.error("--address and --workers are options of --backend ray")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    if args.address is not None and args.workers is not None:
        parser.error("--workers sizes a local cluster: a running one (--address) has its own")
    if args.backend == "serial":
        return SerialBackend()
    return RayBackend(address=args.address, num_cpus=args.workers, plugins=plugins)
