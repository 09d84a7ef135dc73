# SPDX-License-Identifier: GPL-3.0-or-later
"""Accuracy per case group, against the solve's own start and against another version.

    python bench/accuracy_groups.py --out A.json [--root DIR] [--groups units poses ...]
    python bench/accuracy_groups.py --compare BEFORE.json AFTER.json   # the table
    python bench/accuracy_groups.py --out A.json --dead-zone 5 10       # other frame constants

Each case is solved by the stretch transfer and by its own start, the deformation-gradient
transfer in the target's frames (``method="local_deformation_gradient"``); ``rel`` is written
per case with the iterations and inverted triangles. ``--root`` solves with another
checkout's solver (a ``git worktree`` of an older commit; its ``solver`` must accept the
``ratio`` argument), so two versions are compared on the same cases. ``--compare`` prints,
per group (the four MakeHuman expression units on their own), the mean ``rel`` of the first
file's stretch solve, the second's, and of the start, the worst ratio of each to the start,
and the median iterations. Accuracy does not depend on the machine's load, so the two runs
need not alternate.

Groups: ``units`` (MakeHuman's four expression units between all six ordered body pairs),
``poses`` (its two poses likewise), ``xexpr``, ``xpose``, ``control`` (makehuman_crosspose_dev),
``composed``, ``ratio`` (poses at a ratio against the rig's poses at that fraction), ``ict``
and ``tubes``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from solver_overrides import add_frame_options, apply_frame_options

HERE = Path(__file__).resolve().parent
GROUPS = ("units", "poses", "xexpr", "xpose", "control", "composed", "ratio", "ict", "tubes")
UNITS = ("mouth-open", "mouth-corner-puller", "eyebrows-left-extern-up", "eye-left-closure")


def cases_of(group: str):
    from cases import composed, crosspose, ict, makehuman_pairs, ratio_cases
    from procedural_meshes import bent_tube_case

    return {
        "units": lambda: makehuman_pairs(poses=False),
        "poses": lambda: makehuman_pairs(expressions=False),
        "xexpr": lambda: crosspose("expr"),
        "xpose": lambda: crosspose("pose"),
        "control": lambda: crosspose("control"),
        "composed": composed,
        "ratio": ratio_cases,
        "ict": lambda: ict(subjects=(0, 2)),
        "tubes": lambda: [bent_tube_case(n) for n in (2000, 10000)],
    }[group]()


def measure(root: str, groups, out: str, args: argparse.Namespace) -> None:
    sys.path.insert(0, str(Path(root).resolve()))
    import solver  # noqa: F401  (before cases.py puts this checkout's own root first)

    sys.path.insert(1, str(HERE))
    from solver import Transfer

    apply_frame_options(args)

    rows = {}
    for group in groups:
        for case in cases_of(group):
            t = Transfer(case.source_rest, case.target_rest, case.faces)
            r = t.solve(case.source_deformed, ratio=case.ratio)
            start = t.solve(
                case.source_deformed, ratio=case.ratio, method="local_deformation_gradient"
            )
            rows[case.name] = {
                "group": group,
                "stretch": case.relative_error(r.positions),
                "start": case.relative_error(start.positions),
                "iterations": r.info.iterations,
                "inverted": r.info.inverted_triangles,
                "inverted_start": start.info.inverted_triangles,
            }
            print(group, case.name, f"{rows[case.name]['stretch']:.4f}", flush=True)
    Path(out).write_text(json.dumps(rows, indent=1) + "\n")


def subgroup(name: str, group: str) -> str:
    if group == "units":
        return next(unit for unit in UNITS if unit in name)
    return group


def compare(before_path: str, after_path: str) -> None:
    before = json.loads(Path(before_path).read_text())
    after = json.loads(Path(after_path).read_text())
    order: dict[str, list[str]] = {}
    for name, row in after.items():
        if name in before:
            order.setdefault(subgroup(name, row["group"]), []).append(name)
    print(
        "| group | cases | before | after | start | worst before / start | worst after / start "
        "| iterations before / after | inverted triangles before / after / start |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for group, names in order.items():

        def values(rows, key, names=names):
            return [rows[n][key] for n in names]

        b, a, s = values(before, "stretch"), values(after, "stretch"), values(after, "start")
        print(
            f"| {group} | {len(names)} | {statistics.mean(b):.4f} | {statistics.mean(a):.4f} | "
            f"{statistics.mean(s):.4f} | {max(x / y for x, y in zip(b, s, strict=True)):.3f} | "
            f"{max(x / y for x, y in zip(a, s, strict=True)):.3f} | "
            f"{statistics.median(values(before, 'iterations')):.0f} / "
            f"{statistics.median(values(after, 'iterations')):.0f} | "
            f"{sum(values(before, 'inverted'))} / {sum(values(after, 'inverted'))} / "
            f"{sum(values(after, 'inverted_start'))} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--root", default=str(HERE.parent), help="checkout whose solver to use")
    parser.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS))
    parser.add_argument("--out", help="write every case's figures here (JSON)")
    parser.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    add_frame_options(parser)
    args = parser.parse_args()
    if args.compare:
        compare(*args.compare)
    elif args.out:
        measure(args.root, args.groups, args.out, args)
    else:
        parser.error("give --out (to measure) or --compare BEFORE AFTER")


if __name__ == "__main__":
    main()
