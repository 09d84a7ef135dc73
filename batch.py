# SPDX-License-Identifier: GPL-3.0-or-later
"""Stretch Transfer from the command line: shape keys and animation, no window needed.

    blender --background scene.blend --python <extension>/batch.py -- \\
        --source Base --target Hero --all-keys --output out.blend
    python <extension>/batch.py scene.blend \\
        --source Base --target Hero --all-keys --output out.blend     # the bpy module

Both forms run the same code: under Blender the arguments after ``--`` are read, under the bpy
module all of them (the .blend file first). Everything goes through the extension's ``api``
module, the code path of the panel's buttons. Every solve is done before anything is written:
the output .blend (and any point cache) appears only when everything asked for succeeded,
each file written to a hidden temporary name and all renamed into place together. The input
file is changed only when ``--output`` names it, and then it is kept as FILE.blend1, as Blender
keeps a file it saves over. See docs/batch.md for the report's fields and examples.

A job file lists many such runs (``command_line/job_files.py`` reads it)::

    python <extension>/batch.py --job job.json --task hero     # one task, by name or index
    python <extension>/batch.py --job job.json --task all      # every task, on every core
    python <extension>/batch.py --job job.json --summary       # the tasks' reports merged

docs/farm.md describes job files and the render farm (Flamenco) that runs their tasks.

This file is only the entry point: the command line is the package ``command_line/`` beside it
(its grammar, a run, a job's tasks, exit codes, job files, enabling the extension), imported as
a top-level package from this folder, as ``solver/`` can be.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = str(Path(__file__).resolve().parent)
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from command_line import program  # noqa: E402  (found through the line above)

if __name__ == "__main__":
    program.main()
