# SPDX-License-Identifier: GPL-3.0-or-later
"""The product's own path on every core: batch.py with 1 and 2 workers, alternately.

    python bench/bench_batch_workers.py              # 28 keys: two rounds of each
    python bench/bench_batch_workers.py --rounds 3

Builds two .blend files from the shared data (ICT-FaceKit: the neutral with its ten expressions
as shape keys and identities A and C as targets; MakeHuman: body 0 with its four expression
units and bodies 1 and 2), then times, alternately:

- ``batch.py FILE --all-keys --target ... --workers K``: every key of both targets of one file
  solved at once on K threads (one run per file);
- ``batch.py --job JOB --task all --workers K``: the same as a job of four tasks (one per
  target), K tasks at once, each in a process of its own.

Every run writes the same keys (checked). Speedups are the median over rounds of each round's
1-worker time over its 2-worker time. Writes bench/results/batch_workers.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SHARED = ROOT.parent / "shared" / "data"
BATCH = ROOT / "batch.py"


def build_files(folder: Path) -> list[tuple[Path, str, list[str]]]:
    """The two .blend files: (path, source object, target objects)."""
    script = f"""
import sys, numpy as np, bpy
bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
def mesh(name, positions, sizes, indices):
    me = bpy.data.meshes.new(name)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    faces = [indices[s:s + n].tolist() for s, n in zip(starts, sizes)]
    me.from_pydata(positions.tolist(), [], faces)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob
def keys(ob, shapes):
    ob.shape_key_add(name="Basis")
    for name, shape in shapes:
        block = ob.shape_key_add(name=name, from_mix=False)
        block.points.foreach_set("co", shape.astype(np.float32).ravel())
        block.value = 0.0
def save(path):
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
ict = np.load({str(SHARED / "ict_facekit" / "ict_family.npz")!r})
sizes, indices = ict["poly_sizes"], ict["poly_indices"]
source = mesh("Neutral", ict["neutral"], sizes, indices)
keys(source, [(str(n), m) for n, m in zip(ict["expr_names"], ict["expr_meshes_on_neutral"])])
for k, name in ((0, "IdentityA"), (2, "IdentityC")):
    mesh(name, ict["subjects"][k], sizes, indices)
save({str(folder / "ict.blend")!r})
mh = np.load({str(SHARED / "makehuman" / "makehuman_dev.npz")!r})
sizes, indices = mh["poly_sizes"], mh["poly_indices"]
source = mesh("Body0", mh["rest"][0], sizes, indices)
keys(source, [(str(n), mh["expr"][0, u]) for u, n in enumerate(mh["unit_names"])])
for k in (1, 2):
    mesh(f"Body{{k}}", mh["rest"][k], sizes, indices)
save({str(folder / "makehuman.blend")!r})
"""
    subprocess.run([sys.executable, "-c", script], check=True, capture_output=True)
    return [
        (folder / "ict.blend", "Neutral", ["IdentityA", "IdentityC"]),
        (folder / "makehuman.blend", "Body0", ["Body1", "Body2"]),
    ]


def run(arguments: list, env: dict) -> float:
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, str(BATCH), *map(str, arguments)], capture_output=True, text=True, env=env
    )
    if done.returncode != 0:
        raise SystemExit(done.stdout + done.stderr)
    return time.perf_counter() - start


def key_digest(path: Path) -> str:
    """What the keys of a file hold, for checking that every run wrote the same."""
    script = f"""
import bpy, hashlib, numpy as np
bpy.ops.wm.open_mainfile(filepath={str(path)!r}, load_ui=False)
h = hashlib.sha256()
for ob in sorted(bpy.data.objects, key=lambda o: o.name):
    if ob.type == "MESH" and ob.data.shape_keys:
        for block in ob.data.shape_keys.key_blocks:
            co = np.empty(len(block.points) * 3, np.float32)
            block.points.foreach_get("co", co)
            h.update(ob.name.encode() + block.name.encode() + co.tobytes())
print(h.hexdigest())
"""
    out = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, text=True)
    return out.stdout.strip().splitlines()[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--output", default=str(HERE / "results" / "batch_workers.json"))
    args = parser.parse_args()
    if not (SHARED / "ict_facekit").is_dir() or not (SHARED / "makehuman").is_dir():
        raise SystemExit(f"needs the shared data in {SHARED}")
    with tempfile.TemporaryDirectory(prefix="bench-batch-workers-") as folder:
        folder = Path(folder)
        user = folder / "user"
        user.mkdir()
        env = {**os.environ, "BLENDER_USER_RESOURCES": str(user)}
        files = build_files(folder)
        tasks = [
            {"name": f"{Path(blend).stem}-{target}", "scene": str(blend), "source": source,
             "target": target, "all_keys": True, "output": f"out/job-{target}.blend"}
            for blend, source, targets in files
            for target in targets
        ]  # fmt: skip
        (folder / "out").mkdir()
        job = folder / "job.json"
        job.write_text(json.dumps({"format": "stretch-transfer-job", "version": 1, "tasks": tasks}))
        seconds: dict[str, list[float]] = {}
        digests: dict[str, set[str]] = {}
        # Seconds of each phase of batch.py (its report's phase_seconds), summed over the files.
        phases: dict[str, dict[str, list[float]]] = {}
        for _ in range(args.rounds):
            for workers in (1, 2):
                label = f"one run per file, {workers} thread{'s' * (workers > 1)}"
                total = 0.0
                for blend, source, targets in files:
                    out = folder / "out" / f"{blend.stem}-{workers}.blend"
                    report = folder / "out" / f"{blend.stem}-{workers}.json"
                    total += run(
                        [blend, "--source", source, "--target", *targets, "--all-keys",
                         "--workers", workers, "--output", out, "--report", report, "--quiet"],
                        env,
                    )  # fmt: skip
                    digests.setdefault(blend.stem, set()).add(key_digest(out))
                    for phase, spent in json.loads(report.read_text())["phase_seconds"].items():
                        phases.setdefault(label, {}).setdefault(phase, []).append(spent)
                seconds.setdefault(label, []).append(total)
                label = f"job of 4 tasks, {workers} process{'es' * (workers > 1)}"
                seconds.setdefault(label, []).append(
                    run(["--job", job, "--task", "all", "--workers", workers, "--quiet"], env)
                )
                for task in tasks:
                    digests.setdefault(task["name"], set()).add(key_digest(folder / task["output"]))
                print({k: round(v[-1], 1) for k, v in seconds.items()}, flush=True)
        assert all(len(d) == 1 for d in digests.values()), "runs wrote different keys"
    rows = {label: statistics.median(s) for label, s in seconds.items()}

    def speedup(one: str, two: str) -> float:
        # Each round's 1- and 2-worker runs follow each other; the machine drifts between
        # rounds, so the ratio is taken within each round, then the median over rounds.
        return statistics.median(a / b for a, b in zip(seconds[one], seconds[two], strict=True))

    result = {
        "keys": 28,
        "median_seconds": rows,
        "speedup_threads": speedup("one run per file, 1 thread", "one run per file, 2 threads"),
        "speedup_processes": speedup("job of 4 tasks, 1 process", "job of 4 tasks, 2 processes"),
        "same_keys_every_run": True,
        # Per round, each phase's seconds summed over both files (the median over rounds).
        "phase_seconds": {
            label: {
                phase: statistics.median(
                    sum(values[r * len(files) : (r + 1) * len(files)]) for r in range(args.rounds)
                )
                for phase, values in by_phase.items()
            }
            for label, by_phase in phases.items()
        },
        "cores": os.cpu_count(),
    }
    print(json.dumps(result, indent=1))
    Path(args.output).write_text(json.dumps({**result, "rounds": seconds}, indent=1))


if __name__ == "__main__":
    main()
