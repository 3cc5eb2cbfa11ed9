"""The Ray backend: chunks as Ray Core tasks, one CPU each (:mod:`filters.assurance.backend`).

Each chunk is one task of :func:`filters.assurance.ray_worker.run_chunk_on_worker`; the model
travels as its files (:class:`~filters.assurance.model_files.ModelFiles`), the chunk's shared
arguments once through the object store. Ray is an optional extra: ``pip install param-reach[cluster]``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

from filters.assurance.model_files import ModelFiles
from filters.assurance.ray_worker import run_chunk_on_worker, scenario_module
from filters.assurance.serial_backend import ChunkFunction, chunk_sizes, progress_bar
from filters.model.value_function import ValueFunction

__all__ = ["DEFAULT_MAX_RETRIES", "RayBackend"]

#: how often Ray runs a chunk again after its worker died (the same task: the same indices)
DEFAULT_MAX_RETRIES = 3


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
        weights = chunk_sizes(chunks, sizes)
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
        with progress_bar(weights, desc, unit) as bar:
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
