"""The backend protocol, and the serial backend: every chunk in this process, in order.

A backend maps a chunk function ``function(vf, shared, chunk)`` over chunks and returns the
results in chunk order (:mod:`filters.assurance.backend` says why the answer does not depend on
where a chunk ran). :class:`SerialBackend` runs them here with the caller's own value function and
threads; :class:`~filters.assurance.ray_backend.RayBackend` runs them as Ray tasks. Both advance one
progress bar (:func:`progress_bar`) by each chunk's size (:func:`chunk_sizes`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from filters.model.value_function import ValueFunction

__all__ = ["Backend", "ChunkFunction", "SerialBackend", "chunk_sizes", "progress_bar"]

#: ``function(vf, shared, chunk) → result``: a module-level function (Ray sends it by reference);
#: ``vf`` is None for a sweep that needs no model
ChunkFunction = Callable[[ValueFunction | None, Any, Any], Any]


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


def progress_bar(sizes: Sequence[int], desc: str | None, unit: str) -> Any:
    """A bar over the chunks' total size, shown only where ``desc`` is given."""
    from tqdm import tqdm

    return tqdm(total=sum(sizes), desc=desc, unit=unit, disable=desc is None)


def chunk_sizes(chunks: Sequence[Any], sizes: Sequence[int] | None) -> list[int]:
    """Each chunk's share of the bar: ``sizes`` (one entry per chunk), or 1 each."""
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
        weights = chunk_sizes(chunks, sizes)
        results = []
        with progress_bar(weights, desc, unit) as bar:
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
