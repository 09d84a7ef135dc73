# SPDX-License-Identifier: GPL-3.0-or-later
"""What changing Quality costs: a key transferred, then transferred again at three qualities.

    .venv/bin/python bench/bench_quality_change.py [--extension DIR] [--rounds 2] [--json PATH]

An artist who tries Fast, then Precise, then Balanced on the same pair changes only how far each
solve goes; the springs and factorisations of the pair are the same. Each case: the key is
transferred once at "balanced" (the first transfer, its setup included), then again with
replace at "fast", "precise" and "balanced". Reported: seconds of the first transfer and of the
three changes, and how many solver setups (``Transfer`` objects) the three changes made.
``--extension`` measures another checkout (``git worktree add /tmp/before REV``), each round in
a fresh process, alternating with this one so that both see the same machine.

Cases: those of ``bench/bench_ratio_slider.py``, the procedural bent tube (10k vertices) and,
when ``../shared/data`` is present, MakeHuman body 0 onto body 1 (13,380 vertices) for an
expression and a pose.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHANGES = ("fast", "precise", "balanced")


def measure(extension_root: Path) -> list[dict]:
    """In a fresh process: every case with the extension in ``extension_root``."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "scripts"))
    import temporary_folders
    from bench_ratio_slider import case_scene, cases

    from command_line import extension_loader

    os.environ.setdefault("BLENDER_USER_RESOURCES", str(temporary_folders.make("st-bench-")))
    import bpy

    extension = extension_loader.enable(
        bpy,
        extension_root,
        repo_module="stretch_transfer_bench",
        make_folder=lambda: temporary_folders.make("st-bench-repo-"),
    )
    api = extension_loader.api_module(extension)
    transfer_type = sys.modules[f"{extension.__name__}.solver.stretch_transfer"].Transfer
    made = []
    original_init = transfer_type.__init__

    def counting_init(self, *args, **kwargs):
        made.append(1)
        original_init(self, *args, **kwargs)

    transfer_type.__init__ = counting_init
    rows = []
    for case in cases():
        name, source_rest = case[:2]
        source, target = case_scene(bpy, api, case)
        started = time.perf_counter()
        api.transfer_shape_key(source, "Deformed", target, quality="balanced")
        first = time.perf_counter() - started
        made.clear()
        seconds = {}
        for quality in CHANGES:
            started = time.perf_counter()
            api.transfer_shape_key(source, "Deformed", target, quality=quality, replace=True)
            seconds[quality] = time.perf_counter() - started
        rows.append(
            {
                "case": name,
                "vertices": len(source_rest),
                "first_transfer_s": first,
                "change_s": seconds,
                "three_changes_s": sum(seconds.values()),
                "setups_in_changes": len(made),
            }
        )
    return rows


def revision(root: Path) -> str:
    done = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return done.stdout.strip() or str(root.name)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--extension", type=Path, help="another checkout to measure beside this")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--json", type=Path, default=ROOT / "bench" / "results" / "quality_change.json"
    )
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print("RESULT " + json.dumps(measure(args.child)), flush=True)
        sys.stdout.flush()
        os._exit(0)  # the bpy 4.2 module can crash in Python's shutdown (scripts/run_pytest.py)
    versions = ([args.extension.resolve()] if args.extension else []) + [ROOT]
    runs: dict[str, list] = {revision(root): [] for root in versions}
    for _ in range(args.rounds):
        for root in versions:
            done = subprocess.run(
                [sys.executable, __file__, "--child", str(root)],
                capture_output=True,
                text=True,
                check=True,
            )
            line = next(x for x in done.stdout.splitlines() if x.startswith("RESULT "))
            runs[revision(root)].append(json.loads(line.removeprefix("RESULT ")))
    print("| version | case | first transfer s | three quality changes s | setups in the changes |")
    print("| --- | --- | --- | --- | --- |")
    for version, rounds in runs.items():
        for k, row in enumerate(rounds[0]):
            first = statistics.median(r[k]["first_transfer_s"] for r in rounds)
            changes = statistics.median(r[k]["three_changes_s"] for r in rounds)
            print(
                f"| {version} | {row['case']} | {first:.2f} | {changes:.2f} "
                f"| {row['setups_in_changes']} |"
            )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rounds": args.rounds, "runs": runs}, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
