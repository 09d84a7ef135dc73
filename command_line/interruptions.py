# SPDX-License-Identifier: GPL-3.0-or-later
"""SIGINT and SIGTERM as an exception (:class:`Interrupted`): a run stops cleanly, leaving
every output as it found it.

A block that must finish holds them back with ``api.signals_held()``, the one deferral the
files are written under (``blender_data/output_files.py``): the handler below is swapped for a
note meanwhile and runs when the block is done.
"""

from __future__ import annotations

import signal


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: stop, leaving every output as it was (or as written)."""

    def __init__(self, number: int) -> None:
        super().__init__(signal.Signals(number).name)
        self.number = number


def interrupt(number: int, _frame) -> None:
    """The handler of SIGINT and SIGTERM while the program runs."""
    raise Interrupted(number)
