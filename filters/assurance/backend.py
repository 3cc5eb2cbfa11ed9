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
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from filters.cli import import_plugin
from filters.model.blas_threads import numpy_blas_limit
from filters.model.file_format import METADATA_FILE, WEIGHTS_FILE, save_model
from filters.model.query_options import QueryOptions
from filters.model.value_function import ValueFunction, load_value_function
from safe_envs.scenarios import is_scenario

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
    "single_threaded_jax_environment",
    "using_backend",
]

BACKENDS = ("serial", "ray")
#: how often Ray runs a chunk again after its worker died (the same task: the same indices)
DEFAULT_MAX_RETRIES = 3
#: ``function(vf, shared, chunk) → result``: a module-level function (Ray sends it by reference);
#: ``vf`` is None for a sweep that needs no model
ChunkFunction = Callable[[ValueFunction | None, Any, Any], Any]
#: XLA's flags in a worker: one thread for jax's CPU computations (the grid solver's)
WORKER_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")


class Backend(Protocol):
    """Maps a chunk function over chunks and returns the results in chunk order."""

    name: str

    def map(
        self,
        function: ChunkFunction,
        vf: ValueFunction | None,
        shared: Any,
        chunks: Sequence[Any],
        *,
        sizes: Sequence[int] | None = None,
        desc: str | None = None,
        unit: str = "chunk",
    ) -> list[Any]: ...

    def close(self) -> None: ...


def _progress_bar(sizes: Sequence[int], desc: str | None, unit: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=sum(sizes), desc=desc, unit=unit, disable=desc is None)


def _sizes(chunks: Sequence[Any], sizes: Sequence[int] | None) -> list[int]:
    if sizes is None:
        return [1] * len(chunks)
    if len(sizes) != len(chunks):
        raise ValueError(f"sizes has {len(sizes)} entries for {len(chunks)} chunks")
    return [int(size) for size in sizes]


class SerialBackend:
    """Every chunk in this process, in order, with the caller's own value function and threads."""

    name = "serial"

    def map(
        self,
        function: ChunkFunction,
        vf: ValueFunction | None,
        shared: Any,
        chunks: Sequence[Any],
        *,
        sizes: Sequence[int] | None = None,
        desc: str | None = None,
        unit: str = "chunk",
    ) -> list[Any]:
        """``[function(vf, shared, chunk) for chunk in chunks]``; a bar when ``desc`` is given,
        advancing by each chunk's entry of ``sizes`` (default 1)."""
        weights = _sizes(chunks, sizes)
        results = []
        with _progress_bar(weights, desc, unit) as bar:
            for chunk, size in zip(chunks, weights, strict=True):
                results.append(function(vf, shared, chunk))
                bar.update(size)
        return results

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> SerialBackend:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# ----- the model, as files ------------------------------------------------------------------
@dataclass(frozen=True)
class ModelFiles:
    """A value function as the bytes of its two files, the SHA-256 of its weights and its query
    options: what a worker loads (a few hundred kB through the object store).

    The files are written from the driver's model in memory (:func:`filters.model.file_format.save_model`),
    so the worker gets exactly the weights and metadata the driver uses, even for a model that was
    never saved or whose folder changed since it was loaded.
    """

    scenario: str
    metadata: bytes
    weights: bytes
    weights_sha256: str
    options: QueryOptions

    @classmethod
    def of(cls, vf: ValueFunction) -> ModelFiles:
        with tempfile.TemporaryDirectory(prefix="param-reach-model-") as folder:
            save_model(folder, vf.network, dict(vf.metadata))
            metadata = (Path(folder) / METADATA_FILE).read_bytes()
            weights = (Path(folder) / WEIGHTS_FILE).read_bytes()
        return cls(vf.scenario, metadata, weights, hashlib.sha256(weights).hexdigest(), vf.options)

    @property
    def key(self) -> str:
        """Identifies the model and its options (a worker loads each once)."""
        text = f"{self.weights_sha256}:{hashlib.sha256(self.metadata).hexdigest()}:{self.options}"
        return hashlib.sha256(text.encode()).hexdigest()

    def load(self) -> ValueFunction:
        """The value function these files hold, on the CPU, after checking the weights against the
        driver's hash; it has no folder (``directory`` None): a worker writes no model file."""
        received = hashlib.sha256(self.weights).hexdigest()
        if received != self.weights_sha256:
            raise ValueError(
                f"the {self.scenario} model's weights arrived with SHA-256 {received}, not the driver's "
                f"{self.weights_sha256}: corrupted in transit"
            )
        if not is_scenario(self.scenario):
            raise ValueError(
                f"scenario {self.scenario!r} is not registered on this worker: pass the module that registers "
                "it as a plugin (--plugin MODULE, or RayBackend(plugins=[...])) and make it importable there"
            )
        if json.loads(self.metadata).get("weights_sha256") != self.weights_sha256:
            raise ValueError(f"the {self.scenario} model's metadata names other weights than the ones sent")
        with tempfile.TemporaryDirectory(prefix="param-reach-model-") as folder:
            (Path(folder) / METADATA_FILE).write_bytes(self.metadata)
            (Path(folder) / WEIGHTS_FILE).write_bytes(self.weights)
            vf = load_value_function(folder, expected_scenario=self.scenario)
        vf.directory = None
        return vf.with_options(self.options)


# ----- what runs on a worker ------------------------------------------------------------------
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


def _with_driver_path(runtime_env: dict[str, Any] | None) -> dict[str, Any]:
    """``runtime_env`` with the driver's import path as the workers' PYTHONPATH (unless it sets one):
    on a local cluster, whatever the driver imports (a plugin beside it) a worker imports too."""
    runtime_env = dict(runtime_env or {})
    env_vars = dict(runtime_env.get("env_vars") or {})
    folders = [os.path.abspath(entry or os.curdir) for entry in sys.path]
    env_vars.setdefault("PYTHONPATH", os.pathsep.join(dict.fromkeys(f for f in folders if os.path.isdir(f))))
    runtime_env["env_vars"] = env_vars
    return runtime_env


_REMOTE_TASK: Any = None


def _remote_task(ray: Any) -> Any:
    """:func:`run_chunk_on_worker` as a Ray remote function, made once per process."""
    global _REMOTE_TASK
    if _REMOTE_TASK is None:
        _REMOTE_TASK = ray.remote(run_chunk_on_worker)
    return _REMOTE_TASK


class RayBackend:
    """Chunks as Ray Core tasks (one CPU each) on a local cluster started for the run or a running one.

    ``address``: None starts a local cluster of ``num_cpus`` CPUs (default: ``os.cpu_count()``) on
    the first map, whose workers import from the driver's path, and stops it on :meth:`close`;
    otherwise a running cluster (``"auto"``, ``"HOST:6379"`` or ``"ray://HOST:10001"``) that
    :meth:`close` disconnects from. Where Ray is already initialised in this process, its cluster
    is used and left running. ``plugins``: modules every worker imports first (a plugin scenario's
    module is added on its own where it defines the model's system). ``max_retries``: how often a
    chunk whose worker died runs again. ``runtime_env``: Ray's, e.g. to ship a plugin's folder to
    the nodes of a multi-machine cluster.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        plugins: Sequence[str] = (),
        max_retries: int = DEFAULT_MAX_RETRIES,
        runtime_env: dict[str, Any] | None = None,
    ):
        if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
            raise ValueError(f"num_cpus must be a positive integer, got {num_cpus!r}")
        if address is not None and num_cpus is not None:
            raise ValueError("num_cpus sizes a local cluster: a running cluster (address) has its own CPUs")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
        if isinstance(plugins, str):
            plugins = (plugins,)
        self.address, self.num_cpus, self.max_retries = address, num_cpus, max_retries
        self.plugins, self.runtime_env = tuple(plugins), runtime_env
        self._connected = False  # whether this backend called ray.init (and so ray.shutdown on close)

    def _ray(self) -> Any:
        try:
            import ray
        except ImportError as error:
            raise ImportError(
                "the ray backend needs Ray: pip install 'param-reach[cluster]' (or pip install 'ray>=2.9')"
            ) from error
        if not ray.is_initialized():
            if self.address is None:
                cpus = self.num_cpus or os.cpu_count() or 1
                runtime_env = _with_driver_path(self.runtime_env)
                ray.init(address="local", num_cpus=cpus, include_dashboard=False, runtime_env=runtime_env)
            else:
                ray.init(address=self.address, include_dashboard=False, runtime_env=self.runtime_env)
            self._connected = True
        return ray

    def cpus(self) -> int:
        """The cluster's CPUs: how many chunks run at once."""
        return int(self._ray().cluster_resources().get("CPU", 0))

    def map(
        self,
        function: ChunkFunction,
        vf: ValueFunction | None,
        shared: Any,
        chunks: Sequence[Any],
        *,
        sizes: Sequence[int] | None = None,
        desc: str | None = None,
        unit: str = "chunk",
    ) -> list[Any]:
        """One task per chunk; the bar advances as chunks finish (in any order), and the results are
        returned in chunk order. The first chunk that fails raises here (the others are cancelled).
        ``vf`` None: no model is sent, and ``function`` gets None."""
        weights = _sizes(chunks, sizes)
        if not chunks:
            return []
        ray = self._ray()
        plugins = self.plugins
        extra = None if vf is None else scenario_module(vf)
        if extra is not None and extra not in plugins:
            plugins = (*plugins, extra)
        task = _remote_task(ray).options(num_cpus=1, max_retries=self.max_retries)
        model = None if vf is None else ray.put(ModelFiles.of(vf))
        common = ray.put(shared)
        refs = [task.remote(model, plugins, function, common, chunk) for chunk in chunks]
        position = {ref: index for index, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending = list(refs)
        with _progress_bar(weights, desc, unit) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    index = position[ref]
                    results[index] = self._result(ray, ref, index, pending)
                    bar.update(weights[index])
        return results

    def _result(self, ray: Any, ref: Any, index: int, pending: list[Any]) -> Any:
        """The chunk's result, or its error after cancelling the chunks still to run."""
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError:
            for other in pending:
                ray.cancel(other)
            raise  # the chunk's own exception type (Ray's error derives from it), with the worker's traceback
        except ray.exceptions.RayError as error:
            for other in pending:
                ray.cancel(other)
            raise RuntimeError(
                f"chunk {index} did not finish after {self.max_retries + 1} tries (its worker died each time): {error}"
            ) from error

    def close(self) -> None:
        """Stop the local cluster this backend started, or disconnect from the running one."""
        if self._connected:
            import ray

            ray.shutdown()
            self._connected = False

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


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
