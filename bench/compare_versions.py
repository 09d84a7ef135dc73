# SPDX-License-Identifier: GPL-3.0-or-later
"""Two versions of the solver timed in alternation, so that both see the same machine.

    git worktree add /tmp/before <commit>
    python bench/compare_versions.py /tmp/before . [--group poses|ict|tube200k] [--rounds 2]
    python bench/compare_versions.py /tmp/before . --after-options '{"frames": "world"}'

Seconds on this 2-core machine drift by 30-40% over an hour, so two benchmark runs of
different code taken at different times cannot be compared; here each round runs every case
once with the first version, then once with the second, each in a fresh process. Prints the
first-pose and further-pose seconds (median over rounds) and iterations of each version, and
the ratio second / first.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

GROUPS = ("poses", "expressions", "ict", "tubes", "tube200k", "crosspose", "composed")


def worker(root: str, group: str, options: dict) -> None:
    """Run one group's cases with the solver found in ``root``; print one JSON line."""
    sys.path.insert(0, str(Path(root).resolve()))
    import solver  # noqa: F401  (before cases.py puts this checkout's own root first)

    sys.path.insert(1, str(Path(__file__).resolve().parent))
    from cases import composed, crosspose, ict, makehuman, procedural

    from solver import Transfer

    cases = {
        "poses": lambda: makehuman(targets=(1, 2), expressions=False),
        "expressions": lambda: makehuman(targets=(1, 2), poses=False),
        "ict": lambda: ict(subjects=(0, 2)),
        "tubes": lambda: procedural((2_000, 10_000, 50_000)),
        "tube200k": lambda: procedural((200_000,)),
        "crosspose": lambda: [c for g in ("pose", "expr", "control") for c in crosspose(g)],
        "composed": composed,
    }[group]()
    rows = []
    for case in cases:
        start = time.perf_counter()
        t = Transfer(case.source_rest, case.target_rest, case.faces, **options)
        t.solve(case.source_deformed)
        first = time.perf_counter() - start
        t.forget_shapes()
        start = time.perf_counter()
        again = t.solve(case.source_deformed)
        rows.append([case.name, first, time.perf_counter() - start, again.info.iterations])
    print(json.dumps(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--group", choices=GROUPS, default="poses")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--after-options",
        default="{}",
        help="JSON keyword arguments of the after version's Transfer, e.g. "
        '\'{"frames": "world"}\'',
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.before, args.group, json.loads(args.after_options))
        return
    runs: dict[str, list] = {"before": [], "after": []}
    for _ in range(args.rounds):
        for label in runs:
            root = getattr(args, label)
            options = args.after_options if label == "after" else "{}"
            command = [sys.executable, __file__, root, root, "--group", args.group]
            out = subprocess.run(
                [*command, "--worker", "--after-options", options],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            runs[label].append(json.loads(out.strip().splitlines()[-1]))
    print(
        "| case | first s before | first s after | further s before | further s after | "
        "iterations before / after | further after / before |"
    )
    print("|---|---|---|---|---|---|---|")
    ratios: dict[str, list[float]] = {"first": [], "further": []}
    for k, (name, *_) in enumerate(runs["before"][0]):
        med = {
            label: [statistics.median(r[k][col] for r in rounds) for col in (1, 2)]
            for label, rounds in runs.items()
        }
        its = (runs["before"][0][k][3], runs["after"][0][k][3])
        ratios["first"].append(med["after"][0] / med["before"][0])
        ratios["further"].append(med["after"][1] / med["before"][1])
        print(
            f"| {name} | {med['before'][0]:.2f} | {med['after'][0]:.2f} | {med['before'][1]:.2f} "
            f"| {med['after'][1]:.2f} | {its[0]} / {its[1]} | {ratios['further'][-1]:.2f} |"
        )
    iterations = {
        label: statistics.median(row[3] for row in rounds[0]) for label, rounds in runs.items()
    }
    print(
        f"\nMedians over the group: first after/before {statistics.median(ratios['first']):.2f}, "
        f"further after/before {statistics.median(ratios['further']):.2f}, iterations "
        f"{iterations['before']:.0f} before / {iterations['after']:.0f} after."
    )


if __name__ == "__main__":
    main()
