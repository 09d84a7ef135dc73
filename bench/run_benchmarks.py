# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark: offset copy, deformation-gradient transfer, single-level and multigrid stretch.

Every (case, method) runs in its own process (bench/measure_case.py) so that peak memory is
that run's own. Results go to bench/results/benchmarks.json and, as tables, to
bench/results/benchmark_tables.md (docs/benchmarks.md quotes the rows its decisions rest on).

    python bench/run_benchmarks.py              # all cases (20 to 35 minutes on 2 cores)
    python bench/run_benchmarks.py --quick      # a subset, for a smoke run
    python bench/run_benchmarks.py --from-json  # the tables again from benchmarks.json, no run
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from cases import all_specs

HERE = Path(__file__).resolve().parent
METHODS = (
    ("offset", "off", "offset copy"),
    ("deformation_gradient", "off", "deformation gradient"),
    ("local_deformation_gradient", "off", "local deformation gradient"),
    ("stretch", "off", "stretch, single level"),
    ("stretch", "on", "stretch, multigrid"),
)
# Where the target stands in another rest pose, the stretch solve in world axes too (the
# default before the target's own frames), so the tables show what the frames change.
WORLD_FRAMES = ("stretch-world", "off", "stretch, world axes")


def run(spec: dict, method: str, multigrid: str, repeats: int) -> dict:
    command = [
        sys.executable,
        str(HERE / "measure_case.py"),
        json.dumps(spec),
        method,
        multigrid,
        str(repeats),
    ]
    done = subprocess.run(
        command,
        capture_output=True,
        text=True,
        cwd=HERE,
        check=False,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    if done.returncode != 0:
        return {
            "case": json.dumps(spec),
            "method": method,
            "multigrid": multigrid,
            "error": done.stderr.strip().splitlines()[-1] if done.stderr else "failed",
        }
    return json.loads(done.stdout.strip().splitlines()[-1])


TABLES_HEADER = """\
<!-- SPDX-License-Identifier: GPL-3.0-or-later -->
# Benchmark tables

Written by `bench/run_benchmarks.py` from `bench/results/benchmarks.json`; do not edit by hand.
Machine, cases and units: docs/benchmarks.md. Errors are per-vertex distances to the case's
reference in mean edge lengths of the target; "DG" is the deformation-gradient transfer.

"""


def fmt(x, digits=2):
    return "–" if x is None else f"{x:.{digits}f}"


def speed_table(rows: list[dict]) -> str:
    lines = [
        "| case | vertices | method | first pose s | further pose s | iterations | "
        "t(1e-3) | t(1e-4) | t(1e-5) | t(1e-6) | first / DG | further / DG |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    dg = {r["case"]: r for r in rows if r.get("method") == "deformation_gradient"}
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['case']} | | {r['method']} | failed: {r['error']} |||||||||")
            continue
        label = _label(r)
        tt = r.get("time_to", {})
        cells = [
            fmt(tt[k]["first"]) if tt.get(k) else "–" for k in ("1e-03", "1e-04", "1e-05", "1e-06")
        ]
        base = dg.get(r["case"])
        ratio_first = r["first_seconds"] / base["first_seconds"] if base else None
        ratio_further = r["further_seconds"] / base["further_seconds"] if base else None
        lines.append(
            f"| {r['case']} | {r['vertices']} | {label} | {fmt(r['first_seconds'])} | "
            f"{fmt(r['further_seconds'])} | {r['iterations']} | {' | '.join(cells)} | "
            f"{fmt(ratio_first, 1)} | {fmt(ratio_further, 1)} |"
        )
    return "\n".join(lines)


def quality_table(rows: list[dict]) -> str:
    lines = [
        "| case | method | error mean / max | aligned error mean / max | inverted (guess) | "
        "free vertices | peak MB |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            continue
        lines.append(
            f"| {r['case']} | {_label(r)} | {r['error_mean']:.3f} / {r['error_max']:.2f} | "
            f"{r['aligned_error_mean']:.3f} / {r['aligned_error_max']:.2f} | "
            f"{r['inverted']} ({r['inverted_in_guess']}) | {r['free_vertices']} | "
            f"{r['peak_rss_mb']:.0f} |"
        )
    return "\n".join(lines)


SUMMARY_GROUPS = {
    "MakeHuman poses": lambda r: (
        r["case"].startswith("makehuman") and (" walk " in r["case"] or " wave " in r["case"])
    ),
    "MakeHuman expressions": lambda r: (
        r["case"].startswith("makehuman") and not (" walk " in r["case"] or " wave " in r["case"])
    ),
    "ICT expressions": lambda r: r["case"].startswith("ict"),
    "cross-pose poses": lambda r: r["case"].startswith("crosspose pose"),
    "cross-pose expressions": lambda r: r["case"].startswith("crosspose expr"),
    "cross-pose controls": lambda r: r["case"].startswith("crosspose control"),
    "composed cross-pose poses": lambda r: r["case"].startswith("composed"),
    "bent tubes": lambda r: r["case"].startswith("bent tube") and r.get("solver") != "newton",
}


def summary(rows: list[dict]) -> str:
    """Per group: the numbers the goals talk about (seconds and iterations as medians, rel
    as the mean over the group's cases, as the goals state it)."""
    out = []
    for name, test in SUMMARY_GROUPS.items():
        for method, mg, label in (*METHODS, WORLD_FRAMES):
            sel = [
                r
                for r in rows
                if "error" not in r and test(r) and r["method"] == method and r["multigrid"] == mg
            ]
            if not sel:
                continue
            out.append(
                f"| {name} | {label} | {len(sel)} | "
                f"{statistics.mean(r['rel'] for r in sel):.3f} | "
                f"{statistics.median(r['first_seconds'] for r in sel):.2f} | "
                f"{statistics.median(r['further_seconds'] for r in sel):.2f} | "
                f"{statistics.median(r['iterations'] for r in sel):.0f} | "
                f"{statistics.median(r['aligned_error_mean'] for r in sel):.3f} |"
            )
    head = (
        "| group | method | cases | mean rel | median first s | median further s | "
        "median iterations | median aligned error |\n|---|---|---|---|---|---|---|---|\n"
    )
    return head + "\n".join(out)


def _label(r: dict) -> str:
    if r.get("solver") == "newton":
        return "stretch, Newton-Raphson (direct)"
    for method, mg, label in (*METHODS, WORLD_FRAMES):
        if r["method"] == method and r["multigrid"] == mg:
            return label
    return f"{r['method']} ({r['multigrid']})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", default=str(HERE / "results" / "benchmarks.json"))
    parser.add_argument("--tables", default=str(HERE / "results" / "benchmark_tables.md"))
    parser.add_argument(
        "--from-json", action="store_true", help="write the tables from --output, run nothing"
    )
    args = parser.parse_args()
    if args.from_json:
        rows = json.loads(Path(args.output).read_text())
    else:
        rows = []
        for spec in all_specs(args.quick):
            repeats = 1 if spec.get("vertices", 0) >= 200_000 else args.repeats  # minutes each
            methods = [("stretch", "off", "")] if spec.get("solver") == "newton" else METHODS
            if spec["kind"] in ("crosspose", "composed"):
                methods = (*methods, WORLD_FRAMES)
            for method, mg, _ in methods:
                row = run(dict(spec), method, mg, repeats)
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(rows, indent=1))
    tables = (
        "### Speed\n\n"
        + speed_table(rows)
        + "\n\n### Quality and memory\n\n"
        + quality_table(rows)
        + "\n\n### Summary\n\n"
        + summary(rows)
    )
    Path(args.tables).write_text(TABLES_HEADER + tables + "\n")
    print(tables)


if __name__ == "__main__":
    main()
