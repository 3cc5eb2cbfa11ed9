"""Each thread's last few value passes of a numpy network, kept for a gradient query of the same inputs.

Why: a worst-case opponent asks ∇V at the very states a filter has just checked (SB3's training
envs do so at every step), and the value pass is the forward half of that gradient query. A pass
whose inputs equal a kept one's bit for bit is the same forward, so the gradient query that finds
it runs only its backward pass, and answers the same bits as a fresh query. This module imports
only numpy and the standard library.
"""

from __future__ import annotations

import threading

import numpy as np

#: batches of at least this many states keep their value pass for a gradient query of the same
#: inputs (below it, the copies and comparisons would cost about what they save; 16 covers
#: SB3's usual 16 training envs, whose worst-case pursuer asks ∇V where the filter just asked V)
MEMO_ROWS = 16
#: how many of a thread's last value passes it keeps (a filter's check, then its look-ahead's
#: successors, come before the opponent's gradient query of the first)
MEMO_ENTRIES = 3

#: one kept pass: its inputs (states, τ, β), its layers' pre-activations and its network output
Entry = tuple[tuple[np.ndarray, ...], list[np.ndarray], np.ndarray]


class ForwardMemo:
    """The last :data:`MEMO_ENTRIES` value passes of each thread (of batches of :data:`MEMO_ROWS`
    states or more), each used at most once."""

    def __init__(self):
        self._local = threading.local()

    def entries(self) -> list[Entry]:
        """This thread's kept passes (inputs, pre-activations, output), oldest first."""
        entries = getattr(self._local, "entries", None)
        if entries is None:
            entries = self._local.entries = []
        return entries

    def remember(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray, layers: list[np.ndarray], correction: np.ndarray
    ) -> None:
        """Keep a pass (copies of its inputs, which the caller may change), dropping this thread's oldest
        beyond :data:`MEMO_ENTRIES`."""
        entries = self.entries()
        entries.append(((states.copy(), tau.copy(), params.copy()), layers, correction))
        del entries[:-MEMO_ENTRIES]

    def recall(
        self, states: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> tuple[list[np.ndarray], np.ndarray] | None:
        """(pre-activations, output) of one of this thread's last value passes whose inputs equal
        these (the same bits, so the same forward), else None. Each is used once."""
        if len(states) < MEMO_ROWS:
            return None
        entries = self.entries()
        given = (states, tau, params)
        for index, (inputs, layers, correction) in enumerate(entries):
            if all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(inputs, given, strict=True)):
                del entries[index]
                return layers, correction
        return None
