# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line's exit codes, their meanings (docs/batch.md's table) and its one error type."""

from __future__ import annotations

import signal

PROGRAM = "stretch-transfer batch"

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_MISSING = 3
EXIT_MISMATCH = 4
EXIT_SOLVE = 5
EXIT_WRITE = 6
EXIT_INTERRUPTED = 128  # plus the signal's number, as shells report a process a signal stopped
EXIT_CODES = {
    EXIT_OK: "everything asked for was written",
    EXIT_INTERNAL: "an unexpected error (a bug: the traceback is printed)",
    EXIT_USAGE: "bad arguments or values (unknown option, a value out of range, values the "
    "solver refuses, nothing to do)",
    EXIT_MISSING: "something named is missing: the .blend file cannot be read, or an object, "
    "shape key or vertex group is not in it",
    EXIT_MISMATCH: "objects that cannot be paired: not a mesh, no faces, other vertex counts (at "
    "any frame) or connectivity than the source (without --other-topology, or a target the "
    "source does not cover with it), or a target that must not be written",
    EXIT_SOLVE: "a solve did not converge or failed (see --accept-unconverged)",
    EXIT_WRITE: "an output file (.blend, .pc2, report) cannot be written",
    EXIT_INTERRUPTED + signal.SIGINT: "interrupted by SIGINT (Ctrl+C), and 143 by SIGTERM: "
    "every output is as it was before the run (or, for a signal after the last file, as written)",
}


class BatchError(Exception):
    """A reason to stop with ``code``; the message is the one line printed."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
