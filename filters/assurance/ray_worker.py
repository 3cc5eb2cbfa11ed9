"""What runs on a Ray worker: one thread, the plugins imported, the model loaded once from its files.

:func:`run_chunk_on_worker` is the task :class:`~filters.assurance.ray_backend.RayBackend` sends;
:func:`scenario_module` is the driver's side, the plugin module a worker needs for a user's model.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

from filters.assurance.model_files import ModelFiles
from filters.assurance.serial_backend import ChunkFunction
from filters.cli import import_plugin
from filters.model.blas_threads import numpy_blas_limit
from filters.model.value_function import ValueFunction

__all__ = [
    "WORKER_XLA_FLAGS",
    "run_chunk_on_worker",
    "scenario_module",
    "single_threaded_jax_environment",
]

#: XLA's flags in a worker: one thread for jax's CPU computations (the grid solver's)
WORKER_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")

_WORKER_MODELS: dict[str, ValueFunction] = {}


def _worker_model(model: ModelFiles) -> ValueFunction:
    """The model, loaded once per worker process."""
    vf = _WORKER_MODELS.get(model.key)
    if vf is None:
        vf = _WORKER_MODELS[model.key] = model.load()
    return vf


def _import_plugins(plugins: Sequence[str]) -> None:
    for module in plugins:
        try:
            import_plugin(module)
        except ImportError as error:
            raise ImportError(
                f"--plugin {module}: cannot import it on the Ray worker ({error}); make it importable on every "
                "node (install it there, or ship it with RayBackend(runtime_env=...))"
            ) from error


def single_threaded_jax_environment() -> None:
    """Set up a worker's jax before it is imported (XLA reads its flags once, at import): the CPU
    platform, one XLA thread, and no memory claimed up front (jax's default on an accelerator is
    most of its memory). A no-op once jax is imported in this process."""
    if "jax" in sys.modules:
        return
    flags = os.environ.get("XLA_FLAGS", "").split()
    os.environ["XLA_FLAGS"] = " ".join([*flags, *(flag for flag in WORKER_XLA_FLAGS if flag not in flags)])
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"


def run_chunk_on_worker(
    model: ModelFiles | None, plugins: Sequence[str], function: ChunkFunction, shared: Any, chunk: Any
) -> Any:
    """One chunk in a worker: one thread, the plugins imported, the model (if any) loaded from its files."""
    os.environ["OMP_NUM_THREADS"] = "1"  # filters.model.chunk_pool reads it: no chunk threads here
    single_threaded_jax_environment()
    import torch

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    _import_plugins(plugins)
    vf = None if model is None else _worker_model(model)
    with numpy_blas_limit():
        return function(vf, shared, chunk)


def scenario_module(vf: ValueFunction) -> str | None:
    """The module that defines the model's system, where it is a user's (a plugin) module that a
    worker can import; None for the library's own systems."""
    module = type(vf.system).__module__
    if module == "__main__" or module.split(".")[0] in ("safe_envs", "filters"):
        return None
    return module
