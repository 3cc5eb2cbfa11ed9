"""Running a large batch as chunks over a shared pool of threads, each taking the next chunk when done.

numpy releases the GIL in its matmuls and ufunc loops, so chunks run in parallel on threads.
Taking chunks one at a time from a shared counter balances the load: when another process keeps
a core busy, the thread on that core simply takes fewer chunks, where a pass split evenly over
threads (torch's intra-op pool) waits for the slowest thread at every operation.

A process forked from one that used the pool (gymnasium's async vector envs) has none of its
threads: there every chunk runs in the calling thread. Imports the standard library only.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

__all__ = ["run_in_chunks", "worker_count"]

_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()
_FORKED_CHILD = False


def _forget_pool_in_child() -> None:
    # a forked child has none of the parent's threads; it runs its chunks in the calling thread,
    # so that many env worker processes do not each start a pool
    global _POOL, _POOL_SIZE, _POOL_LOCK, _FORKED_CHILD
    _POOL, _POOL_SIZE, _POOL_LOCK, _FORKED_CHILD = None, 0, threading.Lock(), True


os.register_at_fork(after_in_child=_forget_pool_in_child)


def worker_count() -> int:
    """How many threads a large batch runs on: the CPU cores this process may use, at most
    ``OMP_NUM_THREADS`` where that is set (the usual way to keep numerical libraries from
    threading), and 1 in a forked child."""
    if _FORKED_CHILD:
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    limit = os.environ.get("OMP_NUM_THREADS", "").strip()
    if limit.isdigit() and int(limit) > 0:
        cores = min(cores, int(limit))
    return max(1, cores)


def _pool(workers: int) -> ThreadPoolExecutor:
    """The shared pool of helper threads, grown (replaced) when a query wants more of them."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < workers:
            if _POOL is not None:
                _POOL.shutdown(wait=False)  # its threads end once their current tasks are done
            _POOL, _POOL_SIZE = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="value-chunks"), workers
        return _POOL


def run_in_chunks(count: int, chunk: int, kernel: Callable[[int, int], None]) -> None:
    """Call ``kernel(begin, end)`` for consecutive chunks of ``range(count)``, on up to
    :func:`worker_count` threads that each take the next chunk when done with one (the calling
    thread among them). The first error raised in any chunk is raised here."""
    starts = range(0, count, chunk)
    workers = min(worker_count(), len(starts))
    if workers <= 1:
        for begin in starts:
            kernel(begin, min(begin + chunk, count))
        return
    remaining, lock = iter(starts), threading.Lock()
    failed = threading.Event()

    def take_chunks() -> None:
        while not failed.is_set():
            with lock:
                begin = next(remaining, None)
            if begin is None:
                return
            try:
                kernel(begin, min(begin + chunk, count))
            except BaseException:
                failed.set()
                raise

    helpers = [_pool(workers - 1).submit(take_chunks) for _ in range(workers - 1)]
    try:
        take_chunks()
    finally:
        errors = [helper.exception() for helper in helpers]  # waits for every helper
    for error in errors:
        if error is not None:
            raise error
