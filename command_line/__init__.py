# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line and job files: ``batch.py``, ``blender --command stretch_transfer`` and a
farm's tasks, over the extension's public ``api`` module. From the bottom up:

- ``exit_codes``: the exit codes, their meanings and the one error type (``BatchError``).
- ``job_files``: what a valid job file is, its tasks' records and ``--skip-done``; standard
  library only, so a farm's submitter reads job files with it.
- ``extension_loader``: the extension enabled in a Blender that has not enabled it (standard
  library until called with ``bpy``).
- ``interruptions``: SIGINT and SIGTERM as a clean stop, held back where a block must finish.
- ``arguments``: the grammar, every option and its checks.
- ``single_run``: one run (a command line's or a job task's): open, check, solve, write, report.
- ``job_runs``: a job's tasks, one by one or in processes of their own, and their summary.
- ``program``: the extension enabled, the arguments read, the run or job done, the exit code.

Nothing here imports ``bpy`` or the extension at import time: the program enables the extension
and hands its ``api`` module down (``batch.py`` imports this package from the extension's
folder, where the extension's own package name is not known until Blender enables it). The
``api`` imports under ``TYPE_CHECKING`` say which module that is.
"""
