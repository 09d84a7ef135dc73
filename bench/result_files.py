# SPDX-License-Identifier: GPL-3.0-or-later
"""Writing a benchmark's lines of Markdown into bench/results/."""

from __future__ import annotations

from pathlib import Path


def write_markdown(path: Path, lines: list[str]) -> None:
    """Write ``lines`` to ``path`` (its folder made if missing) and say where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}")
