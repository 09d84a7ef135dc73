# SPDX-License-Identifier: GPL-3.0-or-later
"""The product's own path on every core: batch.py with 1 and 2 workers, alternately.

    python bench/bench_batch_workers.py              # five rounds
    python bench/bench_batch_workers.py --rounds 9

Builds two .blend files from the shared data (ICT-FaceKit: the neutral with nine of its
expressions as shape keys and its three identities as targets, 27 keys; MakeHuman: body 0
with its four expression units and bodies 1 and 2, 8 keys), then times, alternately:

- ``batch.py FILE --all-keys --target ... --workers K``: every key of every target of one file
  solved at once by K workers (this process and K - 1 worker processes), one run per file,
  end to end (starting Python and bpy, enabling the extension, reading, solving, writing);
- ``batch.py --job JOB --task all --workers K``: both files as a job of five tasks (one per
  target), K tasks at once, each in a process of its own.

Every run writes the same keys, bitwise (checked). A speedup is the median over rounds of each
round's 1-worker time over its 2-worker time; the two follow each other, first one then the
other in turn. Each file also gets the speedup it would have if its solve phase halved exactly
and nothing else changed. Writes bench/results/batch_workers.json.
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
# The shape of scene: a source with 9 keys onto 3 targets (27 solves).
ICT_KEYS = 9
ICT_TARGETS = ("IdentityA", "IdentityB", "IdentityC")
# The report's phase that runs on the workers.
SOLVE_PHASE = "set up and solve keys"


def build_files(folder: Path) -> list[tuple[Path, str, list[str]]]:
    """The two .blend files: (path, source object, target objects)."""
    script = f"""
import sys, numpy as np, bpy
ICT_KEYS, ICT_TARGETS = {ICT_KEYS}, {ICT_TARGETS!r}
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
shapes = list(zip(ict["expr_names"], ict["expr_meshes_on_neutral"]))[:ICT_KEYS]
keys(source, [(str(n), m) for n, m in shapes])
for k, name in enumerate(ICT_TARGETS):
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
        (folder / "ict.blend", "Neutral", list(ICT_TARGETS)),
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
    parser.add_argument("--rounds", type=int, default=5)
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
        # Each run's phases (its report's phase_seconds), and what lies outside them: starting
        # Python and bpy, enabling the extension, leaving.
        phases: dict[str, dict[str, list[float]]] = {}
        for round_ in range(args.rounds):
            # Which worker count goes first alternates, since the machine drifts.
            order = (1, 2) if round_ % 2 == 0 else (2, 1)
            for blend, source, targets in files:
                for workers in order:
                    label = f"{blend.stem}: one run, {workers} worker{'s' * (workers > 1)}"
                    out = folder / "out" / f"{blend.stem}-{workers}.blend"
                    report = folder / "out" / f"{blend.stem}-{workers}.json"
                    spent = run(
                        [blend, "--source", source, "--target", *targets, "--all-keys",
                         "--workers", workers, "--output", out, "--report", report, "--quiet"],
                        env,
                    )  # fmt: skip
                    seconds.setdefault(label, []).append(spent)
                    digests.setdefault(blend.stem, set()).add(key_digest(out))
                    split = json.loads(report.read_text())["phase_seconds"]
                    split["outside the run (bpy, extension, exit)"] = spent - sum(split.values())
                    for phase, value in split.items():
                        phases.setdefault(label, {}).setdefault(phase, []).append(value)
            for workers in order:
                label = f"job of {len(tasks)} tasks, {workers} process{'es' * (workers > 1)}"
                seconds.setdefault(label, []).append(
                    run(["--job", job, "--task", "all", "--workers", workers, "--quiet"], env)
                )
                for task in tasks:
                    digests.setdefault(task["name"], set()).add(key_digest(folder / task["output"]))
            print({k: round(v[-1], 2) for k, v in seconds.items()}, flush=True)
        assert all(len(d) == 1 for d in digests.values()), "runs wrote different keys"

    def speedup(one: str, two: str) -> float:
        # The 1- and 2-worker runs of a round follow each other; the ratio is taken within each
        # round, then the median over rounds.
        return statistics.median(a / b for a, b in zip(seconds[one], seconds[two], strict=True))

    result: dict = {"cores": os.cpu_count(), "rounds": args.rounds, "same_keys_every_run": True}
    for blend, _, targets in files:
        one = f"{blend.stem}: one run, 1 worker"
        two = f"{blend.stem}: one run, 2 workers"
        split = {label: {k: statistics.median(v) for k, v in phases[label].items()}
                 for label in (one, two)}  # fmt: skip
        # With perfect use of two cores everything inside the solve phase halves; the rest
        # stays: the most two workers can gain on this file.
        t1 = statistics.median(seconds[one])
        serial = t1 - split[one][SOLVE_PHASE]
        result[blend.stem] = {
            "keys": len(targets) * (ICT_KEYS if blend.stem == "ict" else 4),
            "median_seconds": {one: t1, two: statistics.median(seconds[two])},
            "speedup": speedup(one, two),
            "speedup_if_the_solves_halved": t1 / (serial + split[one][SOLVE_PHASE] / 2),
            "phase_seconds_median": split,
        }
    one, two = (f"job of {len(tasks)} tasks, {k} process{'es' * (k > 1)}" for k in (1, 2))
    result["job"] = {
        "median_seconds": {one: statistics.median(seconds[one]),
                           two: statistics.median(seconds[two])},
        "speedup": speedup(one, two),
    }  # fmt: skip
    print(json.dumps(result, indent=1))
    Path(args.output).write_text(json.dumps({**result, "seconds": seconds}, indent=1))


if __name__ == "__main__":
    main()
