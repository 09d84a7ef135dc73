# SPDX-License-Identifier: GPL-3.0-or-later
"""SIGINT and SIGTERM as an exception (:class:`Interrupted`), held back while a block must
finish (:func:`signals_blocked`): a run stops cleanly, leaving every output as it found it."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

# Signals that arrived inside a signals_blocked() block, or None outside one.
_held_signals: list[int] | None = None


@contextmanager
def signals_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is done, then stop the run as they would have.

    The mask holds them back from this thread; a signal sent to the whole process can still
    reach another thread (Blender's own), and Python then runs its handler here at once, so
    the handler also only notes it while a block lasts (Windows has no masks: the note
    alone holds them).
    """
    global _held_signals
    outer = _held_signals
    if outer is None:
        _held_signals = []
    mask = None
    if hasattr(signal, "pthread_sigmask"):
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a held one is handled here
        caught, _held_signals = _held_signals, outer
        if outer is None and caught:
            raise Interrupted(caught[0])


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: stop, leaving every output as it was (or as written)."""

    def __init__(self, number: int) -> None:
        super().__init__(signal.Signals(number).name)
        self.number = number


def _interrupt(number: int, _frame) -> None:
    if _held_signals is not None:  # inside signals_blocked(): when the block is done
        _held_signals.append(number)
        return
    raise Interrupted(number)
