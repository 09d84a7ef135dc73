# SPDX-License-Identifier: GPL-3.0-or-later
"""The internal struts' ray casting: a uniform grid against a box tree, on the rays a setup casts.

    python bench/bench_strut_casting.py [--repeats 9] [--markdown PATH]

For each mesh the rays and triangles that ``Transfer(...)`` casts are recorded once, then
``first_hits`` is timed on them with each search structure in turn, alternating within this
process so that both see the same machine: the grid (``TriangleGrid``), the tree
(``TriangleTree``) and what ``triangle_index`` chooses. Prints medians in milliseconds, the
grid's crowding (triangles sharing a cell, per registration) and whether all three found the
same hits.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "bench"))

from cases import ict, makehuman  # noqa: E402
from procedural_meshes import bent_tube_case, ngon_cylinder  # noqa: E402
from result_files import write_markdown  # noqa: E402

from solver import Transfer, ray_casting, springs  # noqa: E402


def recorded_casts(source: np.ndarray, target: np.ndarray, faces) -> list[tuple]:
    """The (positions, triangles, origins, directions, limit, own) of each cast that the
    whole spring network of a pair makes (``Transfer.springs``)."""
    casts = []
    cast = springs.first_hits

    def record(index, origins, directions, limit, ignore_vertex=None):
        casts.append((index.positions, index.faces, origins, directions, limit, ignore_vertex))
        return cast(index, origins, directions, limit, ignore_vertex=ignore_vertex)

    springs.first_hits = record
    try:
        Transfer(source, target, faces).springs  # noqa: B018  (built on first use)
    finally:
        springs.first_hits = cast
    return casts


def meshes() -> list[tuple[str, np.ndarray, np.ndarray, object]]:
    rows = []
    for vertices in (2_000, 10_000):
        case = bent_tube_case(vertices)
        rows.append((f"bent tube {len(case.source_rest)}", case))
    rows += [("MakeHuman body 1", c) for c in makehuman(targets=(1,), poses=False)[:1]]
    rows += [("ICT subject 0", c) for c in ict(subjects=(0,), expressions=[0])]
    out = [(name, c.source_rest, c.target_rest, c.faces) for name, c in rows]
    for segments in (256, 1000):
        positions, faces = ngon_cylinder(segments)
        out.append((f"cylinder, {segments}-gon caps", positions, positions * [1.2, 1, 0.9], faces))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument(
        "--markdown", type=Path, default=ROOT / "bench" / "results" / "strut_casting.md"
    )
    args = parser.parse_args()
    structures = {
        "grid": ray_casting.TriangleGrid,
        "tree": ray_casting.TriangleTree,
        "chosen": ray_casting.triangle_index,
    }
    lines = [
        "# `bench/bench_strut_casting.py` (medians of "
        f"{args.repeats}, alternating; ms of building the structure and casting)",
        "",
        "| mesh | rays | triangles | crowding | grid ms | tree ms | chosen | chosen ms | same |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, source, target, faces in meshes():
        casts = recorded_casts(source, target, faces)
        if not casts:
            raise SystemExit(f"{name}: no struts were cast; nothing to time")
        for pts, tris, origins, directions, limit, own in casts:
            seconds = {label: [] for label in structures}
            hits = {}
            chosen = type(ray_casting.triangle_index(pts, tris)).__name__
            for repeat in range(args.repeats):
                for label, build in structures.items():
                    if label == "grid" and chosen != "TriangleGrid" and repeat:
                        continue  # a crowded grid is slow: timed once
                    start = time.perf_counter()
                    found = ray_casting.first_hits(
                        build(pts, tris), origins, directions, limit, ignore_vertex=own
                    )
                    seconds[label].append(time.perf_counter() - start)
                    hits[label] = found
            same = all(
                np.array_equal(hits[k].triangle, hits["tree"].triangle)
                and np.array_equal(hits[k].distance, hits["tree"].distance)
                for k in hits
            )
            ms = {k: 1000 * statistics.median(v) for k, v in seconds.items()}
            crowding = ray_casting.TriangleGrid(pts, tris).crowding
            line = (
                f"| {name} | {len(origins)} | {len(tris)} | {crowding:.0f} | {ms['grid']:.1f} | "
                f"{ms['tree']:.1f} | {chosen[8:].lower()} | {ms['chosen']:.1f} | "
                f"{'yes' if same else 'NO'} |"
            )
            print(line, flush=True)
            lines.append(line)
    lines += [
        "",
        f"The grid is chosen while its crowding is at most {ray_casting.CROWDED_CELL} and a "
        f"triangle spans at most {ray_casting.CELLS_PER_TRIANGLE} cells on average; where it is "
        "not, the grid was timed once.",
    ]
    write_markdown(args.markdown, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
