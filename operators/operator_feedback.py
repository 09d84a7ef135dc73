# SPDX-License-Identifier: GPL-3.0-or-later
"""What the operators show the artist while and after they run: progress and reports."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import bpy

from ..api import NotConvergedError, StretchTransferError

_REDRAW_INTERVAL = 0.25  # seconds between status-line redraws during a long run

ProgressUpdate = Callable[[int, float, str], None]  # (step, share of the step done, what)


@contextmanager
def progress_display(context: bpy.types.Context, steps: int) -> Iterator[ProgressUpdate]:
    """Progress on the cursor and in the status line for a job of ``steps`` steps."""
    window_manager = context.window_manager
    workspace = context.workspace
    window_manager.progress_begin(0, max(steps, 1))
    last_redraw = 0.0

    def update(step: int, fraction: float, what: str) -> None:
        nonlocal last_redraw
        window_manager.progress_update(step + fraction)
        if workspace is not None:
            workspace.status_text_set(f"Stretch Transfer: solving {what}")
        now = time.perf_counter()
        if not bpy.app.background and now - last_redraw > _REDRAW_INTERVAL:
            last_redraw = now
            # A synchronous operator blocks redraws; one forced redraw shows the status line.
            bpy.ops.wm.redraw_timer(type="DRAW_WIN_SWAP", iterations=1)

    try:
        yield update
    finally:
        window_manager.progress_end()
        if workspace is not None:
            workspace.status_text_set(None)


def run_reporting_errors(
    operator: bpy.types.Operator, work: Callable[[], str], report_summary: bool = True
) -> set[str]:
    """Run ``work`` (returning a summary); report the project's errors and cancel on them.

    A solve that did not converge is a warning, any other :class:`StretchTransferError` an
    error; either way nothing was written, since the work computes everything before writing.
    """
    try:
        summary = work()
    except NotConvergedError as error:
        operator.report({"WARNING"}, str(error))
        return {"CANCELLED"}
    except StretchTransferError as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    if report_summary:
        operator.report({"INFO"}, summary)
    return {"FINISHED"}


def poll_with_message(cls, problem: str | None) -> bool:
    """``poll``'s answer; a problem (a sentence) is shown under the greyed-out button."""
    if problem:
        message = str(problem)
        cls.poll_message_set(message[:1].upper() + message[1:])
        return False
    return True
