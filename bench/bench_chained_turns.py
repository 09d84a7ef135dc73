# SPDX-License-Identifier: GPL-3.0-or-later
"""The chained turn of one further pose, this checkout's against another revision's.

    python bench/bench_chained_turns.py [--revision 3de4fc9] [--repeats 7] [--markdown PATH]

On composed and cross-pose MakeHuman cases (bench/cases.py) the target side is set up once,
then ``ChainedTurns.turn_gradients`` of the deformed source is timed with this checkout's
``solver/chained_frames.py`` and with the one at ``--revision`` (read with ``git show``),
alternating within this process so that both see the same machine. Prints the medians in
milliseconds and the largest difference between the two results.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "bench"))

from cases import composed, crosspose  # noqa: E402
from result_files import write_markdown  # noqa: E402

from solver import Transfer  # noqa: E402


def other_module(revision: str, folder: str):
    """``solver/chained_frames.py`` at ``revision``, loaded as a module of the package."""
    text = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{revision}:solver/chained_frames.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(folder) / "chained_frames_other.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("solver.chained_frames_other", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--revision", default="3de4fc9")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--markdown", type=Path, default=ROOT / "bench" / "results" / "chained_turns.md"
    )
    args = parser.parse_args()
    lines = [
        f"# `bench/bench_chained_turns.py --revision {args.revision}` (medians of "
        f"{args.repeats}, alternating; ms of one further pose's chained turn)",
        "",
        f"| case | {args.revision} ms | this checkout ms | largest difference |",
        "|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory(prefix="bench-chain-") as folder:
        other = other_module(args.revision, folder)
        cases = composed()[::2] + crosspose("pose")[::3] + crosspose("expr")[::4]
        for case in cases:
            setup = Transfer(case.source_rest, case.target_rest, case.faces).setup
            if not setup.frames.any_turned:
                continue
            chain = setup.chained_turns
            then = object.__new__(other.ChainedTurns)
            then.__dict__.update(chain.__dict__)
            source = setup.measure_source(case.source_deformed)
            seconds = {"then": [], "now": []}
            results = {}
            for _ in range(args.repeats):
                for label, turns in (("then", then), ("now", chain)):
                    start = time.perf_counter()
                    results[label] = turns.turn_gradients(source.gradients, source.static)
                    seconds[label].append(time.perf_counter() - start)
            ms = {k: 1000 * statistics.median(v) for k, v in seconds.items()}
            gap = float(np.abs(results["then"] - results["now"]).max())
            line = f"| {case.name} | {ms['then']:.1f} | {ms['now']:.1f} | {gap:.1e} |"
            print(line, flush=True)
            lines.append(line)
    write_markdown(args.markdown, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
