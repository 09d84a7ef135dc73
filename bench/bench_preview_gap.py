# SPDX-License-Identifier: GPL-3.0-or-later
"""How far a Ratio slider preview is from where the key then settles (solver level).

    .venv/bin/python bench/bench_preview_gap.py

A drag from ratio 1 down to 0.5 in steps of 0.05, as the interactive worker solves it: each
move a preview (the Fast preset's tolerance 1e-4, no inversion repair) started from the
previous move's result, then the refinement at the default quality started from the preview.
Printed per case: the largest vertex gap (mean edge lengths) between preview and refinement,
and between preview and the same no-repair solve run on to 1e-7, as median and maximum over
the moves.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_ratio_slider import cases  # noqa: E402  (the slider benchmark's meshes)

from solver import Transfer  # noqa: E402

RATIOS = [round(1.0 - 0.05 * i, 2) for i in range(1, 11)]


def gap(a, b, edge: float) -> float:
    return float(np.linalg.norm(a.positions - b.positions, axis=1).max() / edge)


def main() -> None:
    for name, source, deformed, target, faces in cases():
        t = Transfer(source, target, faces)
        result = t.solve(deformed)
        to_refined, to_tight = [], []
        for ratio in RATIOS:
            carried = dict(initial=result.positions, previous=result)
            preview = t.solve(
                deformed, ratio=ratio, tolerance=1e-4, repair_inversions=False, **carried
            )
            after = dict(initial=preview.positions, previous=preview)
            tight = t.solve(deformed, ratio=ratio, tolerance=1e-7, repair_inversions=False, **after)
            refined = t.solve(deformed, ratio=ratio, **after)
            to_tight.append(gap(preview, tight, t.edge_scale))
            to_refined.append(gap(preview, refined, t.edge_scale))
            result = refined
        print(
            f"{name:<22} preview to refinement: median {statistics.median(to_refined):.4f}, "
            f"max {max(to_refined):.4f}; to the no-repair solve at 1e-7: median "
            f"{statistics.median(to_tight):.4f}, max {max(to_tight):.4f} (mean edge lengths)"
        )


if __name__ == "__main__":
    main()
