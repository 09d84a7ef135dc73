# SPDX-License-Identifier: GPL-3.0-or-later
"""The stopping rule checked against the errors: how far each tolerance stops from the end.

    python bench/stopping_rule.py    # about 10 minutes; writes bench/results/stopping_rule.md

A solve stops once no vertex is predicted to move further than ``tolerance`` times the
target's size (the diagonal of its bounding box). For every case where the springs solve
anything (the MakeHuman expression units between all three bodies, the cross-pose
expressions, ICT's expressions, the rippled tube) each tolerance is compared with a solve run
to 1e-8 (about as far as the energy's round-off lets a line search go): the largest distance
of any vertex from it, in mean edge lengths of the target, the change of ``rel`` it makes,
and the iterations. The inversion repair is off, so that both solves run the same stages.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
from cases import crosspose, ict, makehuman_pairs
from procedural_meshes import rippled_tube_case

from solver import Transfer

TOLERANCES = (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)
RESULTS = Path(__file__).resolve().parent / "results" / "stopping_rule.md"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="a few cases only")
    args = parser.parse_args()
    cases = makehuman_pairs(poses=False) + crosspose("expr") + ict(subjects=(0, 2))
    cases.append(rippled_tube_case(3000))
    if args.quick:
        cases = cases[::6]
    rows = []
    for case in cases:
        t = Transfer(case.source_rest, case.target_rest, case.faces, max_iterations=5000)
        tight = t.solve(case.source_deformed, tolerance=1e-8, repair_inversions=False)
        if tight.info.equilibrium_vertices == 0:
            continue
        row = {"case": case.name, "tight_iterations": tight.info.iterations}
        base = case.relative_error(tight.positions)
        for tolerance in TOLERANCES:
            r = t.solve(case.source_deformed, tolerance=tolerance, repair_inversions=False)
            gap = np.linalg.norm(r.positions - tight.positions, axis=1).max() / t.edge_scale
            row[tolerance] = (gap, case.relative_error(r.positions) - base, r.info.iterations)
        rows.append(row)
        print(
            case.name,
            " ".join(f"{k:.0e}:{v[0]:.4f}/{v[2]}" for k, v in row.items() if k in TOLERANCES),
            flush=True,
        )
    lines = [
        "Largest vertex gap to a solve run to 1e-8 (mean edge lengths of the target), the change "
        "of rel, and iterations, per tolerance (`bench/stopping_rule.py`; the inversion repair "
        f"off; {len(rows)} cases where the springs solve anything).",
        "",
        "| tolerance | worst gap (edges) | median gap | worst rel change | median iterations |",
        "|---|---|---|---|---|",
    ]
    for tolerance in TOLERANCES:
        gaps = [row[tolerance][0] for row in rows]
        drel = [abs(row[tolerance][1]) for row in rows]
        its = [row[tolerance][2] for row in rows]
        lines.append(
            f"| {tolerance:.0e} | {max(gaps):.4f} | {statistics.median(gaps):.4f} | "
            f"{max(drel):.5f} | {statistics.median(its):.0f} |"
        )
    tight_its = statistics.median(row["tight_iterations"] for row in rows)
    lines += ["", f"Median iterations to 1e-8: {tight_its:.0f}.", "", "Per case:", ""]
    lines.append("| case | " + " | ".join(f"{t:.0e}" for t in TOLERANCES) + " |")
    lines.append("|---|" + "---|" * len(TOLERANCES))
    for row in rows:
        cells = " | ".join(f"{row[t][0]:.4f} ({row[t][2]})" for t in TOLERANCES)
        lines.append(f"| {row['case']} | {cells} |")
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:14]))


if __name__ == "__main__":
    main()
