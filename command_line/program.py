# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line's program: the extension enabled, the arguments read, a run or a job done,
SIGINT and SIGTERM turned into a clean stop, and the process left with the run's exit code."""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import extension_loader
from .arguments import parse_arguments, script_arguments
from .exit_codes import EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_USAGE, PROGRAM, BatchError
from .interruptions import Interrupted, interrupt
from .job_runs import read_job, run_job
from .single_run import run_once

if TYPE_CHECKING:  # the program hands the extension's api down (see __init__)
    from .. import api  # noqa: F401

TEMPORARY_REPO_MODULE = "stretch_transfer_batch"
# Folders this run made (the temporary extension repository), removed before it exits: a
# technical director runs thousands of these.
_temporary_folders: list[Path] = []


def load_api(bpy) -> Any:
    """The ``api`` module of the Stretch Transfer this script belongs to, enabled.

    In order: the copy already enabled from this folder (an installed extension under
    Blender); any enabled Stretch Transfer (two copies cannot be registered at once); this
    folder enabled from the extensions repository it sits in; or this folder enabled through a
    temporary repository that links to it (a source checkout, or the bpy module in a fresh
    process, where nothing is enabled yet). :mod:`.extension_loader` does it.
    """

    def temporary_repository() -> Path:
        # Remembered for removal before it is made: a signal in between leaves nothing behind.
        folder = Path(tempfile.gettempdir()) / f"stretch-transfer-batch-{uuid.uuid4().hex}"
        _temporary_folders.append(folder)
        folder.mkdir(mode=0o700)
        return folder

    try:
        extension = extension_loader.enable(
            bpy,
            extension_loader.HERE,
            repo_module=TEMPORARY_REPO_MODULE,
            make_folder=temporary_repository,
            reuse="any",
        )
    except RuntimeError as error:
        raise BatchError(EXIT_INTERNAL, str(error)) from None
    return extension_loader.api_module(extension)


def run(arguments: list[str], inside_blender: bool) -> int:
    """Do the whole batch job for this script's ``arguments``; returns the exit code (messages
    already printed)."""
    try:
        # The arguments and a job file are read before Blender is needed: --help, a typo or
        # a bad job file are answered without it, in a fraction of a second.
        try:
            args = parse_arguments(arguments)
        except SystemExit as leave:  # --help
            return int(leave.code or 0)
        job = None if args.job is None else read_job(args)
        try:
            import bpy
        except ImportError:
            raise BatchError(
                EXIT_USAGE, "no bpy module: run this under Blender, or install the bpy module"
            ) from None
        api = load_api(bpy)
    except BatchError as error:
        print(f"{PROGRAM}: error: {error}", file=sys.stderr, flush=True)
        return error.code
    except Interrupted as stop:
        print(f"{PROGRAM}: error: interrupted by {stop}: nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED + stop.number
    if job is not None:
        return run_job(bpy, api, args, job)
    return run_once(bpy, api, args, inside_blender)


def run_guarded(arguments: list[str], inside_blender: bool) -> int:
    """:func:`run`, with SIGINT and SIGTERM stopping it cleanly; the exit code."""
    # SIGTERM (what a render farm sends) stops the run as SIGINT does: by an exception, so that
    # every temporary file and folder is removed on the way out.
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    for number in previous:
        signal.signal(number, interrupt)
    try:
        code = run(arguments, inside_blender)
    except Interrupted as stop:  # a second signal, before run() could answer
        code = EXIT_INTERRUPTED + stop.number
    finally:
        for number in previous:  # nothing stops the clean-up
            signal.signal(number, signal.SIG_IGN)
    sys.stdout.flush()
    sys.stderr.flush()
    while _temporary_folders:  # the extension stays loaded; only its link is removed
        shutil.rmtree(_temporary_folders.pop(), ignore_errors=True)
    for number, handler in previous.items():
        signal.signal(number, handler)
    return code


def command(arguments: list[str]) -> int:
    """Blender's ``blender --command stretch_transfer ARGUMENTS`` (the extension registers it):
    this script's run in the Blender it is installed in, wherever that is; the exit code."""
    return run_guarded(list(arguments), inside_blender=True)


def main() -> None:
    inside_blender = "bpy" in sys.modules  # Blender imports it before running --python
    code = run_guarded(script_arguments(sys.argv, inside_blender), inside_blender)
    if not inside_blender:  # Blender's shutdown, skipped below, would remove its session folder
        session = Path(sys.modules["bpy"].app.tempdir) if "bpy" in sys.modules else None
        if session is not None and session.name.startswith("blender_"):
            shutil.rmtree(session, ignore_errors=True)
    if inside_blender:
        sys.exit(code)
    # The bpy module (4.2) can crash in Python's shutdown once add-on properties with Python
    # callbacks were registered; the work is done and flushed, so leave without it.
    os._exit(code)
