# SPDX-License-Identifier: GPL-3.0-or-later
"""What the springs cost on top of the gradient transfer they start from, timed in alternation.

    python bench/bench_springs_cost.py [--rounds 5] [--root DIR]

Per case, each round times (in this order, in one process, so both see the same machine):

- the gradient transfer's further pose: ``method="local_deformation_gradient"`` on a
  ``Transfer`` that has solved before (``forget_shapes()`` first, so nothing of the shape is
  kept), and the stretch solve's further pose the same way;
- a key from scratch: ``transfer(...)`` (setup included) with the gradient transfer, and
  with the stretch solve.

Prints the medians and the ratios stretch / gradient transfer per case and per group, and
writes bench/results/springs_cost.md (or ``--out``). ``--root`` times the solver of another
checkout (a ``git worktree`` of an older commit) with the same cases.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--root", default=str(HERE.parent), help="checkout whose solver to time")
    parser.add_argument("--out", default=str(HERE / "results" / "springs_cost.md"))
    parser.add_argument("--quick", action="store_true", help="one case per group")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(args.root).resolve()))
    import solver  # noqa: F401  (before cases.py puts this checkout's own root first)

    sys.path.insert(1, str(HERE))
    from cases import crosspose, makehuman

    from solver import Transfer, transfer

    groups = {
        "poses": makehuman(targets=(1, 2), expressions=False),
        "expressions": makehuman(targets=(1, 2), poses=False),
        "cross-pose": crosspose("pose")[::3] + crosspose("expr")[::2],
    }
    if args.quick:
        groups = {name: cases[:1] for name, cases in groups.items()}
    rows = []
    for group, cases in groups.items():
        for case in cases:
            t = Transfer(case.source_rest, case.target_rest, case.faces)
            t.solve(case.source_deformed)  # the pair's own factorisation, once
            times: dict[str, list[float]] = {k: [] for k in ("dg", "st", "dg0", "st0")}
            iterations = 0
            for _ in range(args.rounds):
                for method, key in (("local_deformation_gradient", "dg"), ("stretch", "st")):
                    t.forget_shapes()
                    start = time.perf_counter()
                    r = t.solve(case.source_deformed, method=method)
                    times[key].append(time.perf_counter() - start)
                    if method == "stretch":
                        iterations = r.info.iterations
                for method, key in (("local_deformation_gradient", "dg0"), ("stretch", "st0")):
                    start = time.perf_counter()
                    transfer(
                        case.source_rest,
                        case.source_deformed,
                        case.target_rest,
                        case.faces,
                        method=method,
                    )
                    times[key].append(time.perf_counter() - start)
            med = {k: statistics.median(v) for k, v in times.items()}
            rows.append((group, case.name, med, iterations))
            print(
                f"{case.name:55s} further {med['st']:.3f} / {med['dg']:.3f} = "
                f"{med['st'] / med['dg']:.2f}x  scratch {med['st0']:.3f} / {med['dg0']:.3f} = "
                f"{med['st0'] / med['dg0']:.2f}x  ({iterations} it.)",
                flush=True,
            )
    lines = [
        f"Stretch solve against the gradient transfer it starts from (`bench/bench_springs_cost.py"
        f" --rounds {args.rounds}`): medians of the rounds, seconds, the two timed in "
        "alternation in one process.",
        "",
        "| group | case | further pose s, stretch / gradient | ratio | from scratch s, stretch / "
        "gradient | ratio | iterations |",
        "|---|---|---|---|---|---|---|",
    ]
    for group, name, med, iterations in rows:
        further, scratch = med["st"] / med["dg"], med["st0"] / med["dg0"]
        lines.append(
            f"| {group} | {name} | {med['st']:.3f} / {med['dg']:.3f} | {further:.2f} "
            f"| {med['st0']:.3f} / {med['dg0']:.3f} | {scratch:.2f} | {iterations} |"
        )
    lines += ["", "| group | further pose ratio, median (max) | from scratch ratio, median (max) |"]
    lines.append("|---|---|---|")
    for group in groups:
        further = [m["st"] / m["dg"] for g, _, m, _ in rows if g == group]
        scratch = [m["st0"] / m["dg0"] for g, _, m, _ in rows if g == group]
        lines.append(
            f"| {group} | {statistics.median(further):.2f} ({max(further):.2f}) | "
            f"{statistics.median(scratch):.2f} ({max(scratch):.2f}) |"
        )
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-(len(groups) + 2) :]))


if __name__ == "__main__":
    main()
