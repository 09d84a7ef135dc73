# SPDX-License-Identifier: GPL-3.0-or-later
"""How live is the Ratio slider? Time per slider move on ~10k-vertex meshes, in real Blender.

    .venv/bin/python bench/bench_ratio_slider.py [--quality balanced fast] [--json PATH]

For each case a key is transferred once (the cold solve, with the solver's precomputation),
then its Ratio slider is dragged: small steps (0.05, what a drag produces) from 1.0 down to 0.5
and up to 1.5, and a few large jumps. Each move goes through ``api.set_ratio``, the function
the slider's update calls: read the meshes, look up the cached ``Transfer``, warm-start the
solve from the key's current shape, write the key. Reported per move: wall time, the solver's
share (``info.seconds['total']``), the adapter's share (the rest: reading, cache lookup,
writing), and the solver's iterations. The goal is under 0.05 s per move. Also measured: with
a user interface the solve runs in a worker thread; "UI gap" is the longest the main thread
was kept waiting meanwhile (NumPy and SciPy release the GIL for their heavy work). And the
same drag as the worker solves it: each move as a quick preview (``plan_ratio(...,
preview=True)``: the fast preset's tolerance, no inversion repair), reusing the pair the drag's
first move prepared (``reuse=``); the worker then solves the last move once more at the key's
quality.

Cases: the procedural bent tube (10k vertices, a pose-like bend) and, when ``../shared/data``
is present, MakeHuman body 0 onto body 1 (13,380 vertices) for an expression and a pose.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import run_demo  # noqa: E402  (the demo's loader: this checkout as an extension)

DRAG = [round(1.0 - 0.05 * i, 2) for i in range(1, 11)] + [
    round(0.5 + 0.05 * i, 2) for i in range(1, 21)
]
JUMPS = [0.0, 1.0, 0.3, 1.8, 1.0]


def cases() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, object]]:
    """(name, source rest, source deformed, target rest, Polygons) for each case."""
    from procedural_meshes import bent_tube_case

    tube = bent_tube_case(10_000)
    found = [("bent tube", tube.source_rest, tube.source_deformed, tube.target_rest, tube.faces)]
    path = SHARED / "makehuman" / "makehuman_dev.npz"
    if path.exists():
        from solver import Polygons

        data = np.load(path)
        faces = Polygons(data["poly_sizes"], data["poly_indices"])
        rest = data["rest"].astype(np.float64)
        expression = str(data["unit_names"][0])
        pose = str(data["pose_names"][0])
        found.append((f"makehuman {expression}", rest[0], data["expr"][0, 0], rest[1], faces))
        found.append((f"makehuman {pose}", rest[0], data["posed"][0, 0], rest[1], faces))
    return found


def mesh_object(bpy, name, positions, polygons):
    offsets = np.concatenate([[0], np.cumsum(polygons.sizes)])
    faces = [polygons.indices[a:b].tolist() for a, b in itertools.pairwise(offsets)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(positions, dtype=np.float64).tolist(), [], faces)
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def case_scene(bpy, api, case):
    """A fresh scene with the case's source (its pose as the key "Deformed") and target."""
    _name, source_rest, deformed, target_rest, polygons = case
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    api.clear_cache()
    source = mesh_object(bpy, "source", source_rest, polygons)
    target = mesh_object(bpy, "target", target_rest, polygons)
    source.shape_key_add(name="Basis", from_mix=False)
    key = source.shape_key_add(name="Deformed", from_mix=False)
    key.points.foreach_set("co", np.asarray(deformed, dtype=np.float32).ravel())
    return source, target


def bench_case(bpy, api, case, quality: str) -> dict:
    name, source_rest = case[:2]
    source, target = case_scene(bpy, api, case)

    started = time.perf_counter()
    first = api.transfer_shape_key(source, "Deformed", target, quality=quality)
    cold = time.perf_counter() - started

    def moves(ratios, preview=False):
        rows = []
        planned = None
        for ratio in ratios:
            started = time.perf_counter()
            if preview:  # what the interactive worker does for each move of a drag
                planned = api.plan_ratio(target, "Deformed", ratio, preview=True, reuse=planned)
                result = planned.run()
                api.write_ratio(planned, result)
                info = result.info
            else:
                info = api.set_ratio(target, "Deformed", ratio).info
            wall = time.perf_counter() - started
            solver = info.seconds.get("total", 0.0)
            warm = bool(getattr(info, "warm_started", False))
            rows.append((wall, solver, info.iterations, info.converged, warm))
        return rows

    drag, jumps, preview = moves(DRAG), moves(JUMPS), moves(DRAG, preview=True)
    # The property path (what the slider widget sets), to confirm it costs the same.
    record = target.stretch_transfer_keys["Deformed"]
    started = time.perf_counter()
    for ratio in (0.9, 0.8, 0.7):
        record.ratio = ratio
    property_path = (time.perf_counter() - started) / 3
    assert record.status == "", record.status

    stall = main_thread_stall(api, target, "Deformed", 0.75)

    def summary(rows):
        walls = [r[0] for r in rows]
        return {
            "median_s": statistics.median(walls),
            "p90_s": sorted(walls)[int(0.9 * (len(walls) - 1))],
            "max_s": max(walls),
            "solver_median_s": statistics.median(r[1] for r in rows),
            "adapter_median_s": statistics.median(r[0] - r[1] for r in rows),
            "iterations_median": statistics.median(r[2] for r in rows),
            "all_converged": all(r[3] for r in rows),
            "warm_started_share": sum(r[4] for r in rows) / len(rows),
        }

    return {
        "case": name,
        "vertices": len(source_rest),
        "quality": quality,
        "cold_transfer_s": cold,
        "cold_iterations": first.info.iterations,
        "drag_step_0.05": summary(drag),
        "large_jumps": summary(jumps),
        "drag_preview": summary(preview),
        "property_path_mean_s": property_path,
        "worker": stall,
    }


def main_thread_stall(api, target, key_name: str, ratio: float) -> dict:
    """Run one slider solve in a worker thread, as the interactive UI does, and measure how
    long the main thread (Blender's UI) is kept from running meanwhile: the longest gap
    between the iterations of a loop that wants to run every millisecond."""
    import threading

    solve = api.plan_ratio(target, key_name, ratio)
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", solve.run()))
    started = last = time.perf_counter()
    thread.start()
    longest = 0.0
    while thread.is_alive():
        time.sleep(0.001)
        now = time.perf_counter()
        longest = max(longest, now - last)
        last = now
    api.write_ratio(solve, box["result"])
    return {"solve_s": time.perf_counter() - started, "longest_main_thread_gap_s": longest}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quality", nargs="+", default=["balanced", "fast"])
    parser.add_argument(
        "--json", type=Path, default=ROOT / "bench" / "results" / "ratio_slider.json"
    )
    args = parser.parse_args(run_demo.script_arguments())
    bpy = run_demo.import_bpy()

    api = run_demo.enable_extension(bpy)
    results = [bench_case(bpy, api, case, q) for case in cases() for q in args.quality]

    print(
        f"{'case':<22}{'verts':>7} {'quality':<9}{'cold':>7}  {'drag median':>11} {'p90':>6}"
        f" {'solver':>7} {'adapter':>8} {'iters':>6}  {'jumps median':>12}  {'UI gap':>7}"
        f"  {'preview median':>14} {'p90':>6} {'iters':>6}"
    )
    for r in results:
        d, j, p = r["drag_step_0.05"], r["large_jumps"], r["drag_preview"]
        print(
            f"{r['case']:<22}{r['vertices']:>7} {r['quality']:<9}{r['cold_transfer_s']:>6.2f}s"
            f"  {d['median_s']:>10.3f}s {d['p90_s']:>5.3f}s {d['solver_median_s']:>6.3f}s"
            f" {d['adapter_median_s']:>7.4f}s {d['iterations_median']:>6.0f}"
            f"  {j['median_s']:>11.3f}s  {r['worker']['longest_main_thread_gap_s']:>6.3f}s"
            f"  {p['median_s']:>13.3f}s {p['p90_s']:>5.3f}s {p['iterations_median']:>6.0f}"
        )
    report = {
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_at_end": os.getloadavg(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "blender": bpy.app.version_string,
            "numpy": np.__version__,
        },
        "goal_s_per_move": 0.05,
        "results": results,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    # No Python shutdown: the bpy 4.2 module can crash there (scripts/run_pytest.py).
    run_demo.temporary_folders.leave(main())
