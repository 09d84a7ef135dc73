# SPDX-License-Identifier: GPL-3.0-or-later
"""Job files: ``batch.py --job FILE --task N|all``, ``--skip-done`` and ``--summary``.

A job file names many batch runs (docs/farm.md); each task writes its own output and report,
runs the same way twice, and is skipped by ``--skip-done`` only while it is done and up to date.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_batch import BATCH, error_lines, key_names, open_blend, run_batch, succeeded

pytestmark = pytest.mark.blender

# What differs between two runs of one task: times, and the written files' digests (Blender
# writes memory addresses into a .blend: its bytes differ from save to save, not what it holds).
DIFFERS_BETWEEN_RUNS = (
    "seconds",
    "phase_seconds",
    "keys_per_second",
    "frames_per_second",
    "outputs",
)


@pytest.fixture(scope="module")
def job_folder(bpy_module, tmp_path_factory) -> Path:
    """heads.blend (a source with two keys, three targets) and an out/ folder."""
    import blender_scenes as scenes

    folder = tmp_path_factory.mktemp("job")
    bpy_module.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    base, _hero = scenes.head_pair("Base", "Hero")
    rest = scenes.positions(base)
    scenes.add_shape_key(base, "Smile", scenes.smooth_deformation(rest))
    scenes.add_shape_key(base, "Puff", scenes.smooth_deformation(rest, 0.15))
    for name, amount in (("Villain", -0.1), ("Sidekick", 0.05)):
        scenes.set_positions(scenes.copy_object(base, name), scenes.resculpt(rest, amount))
    bpy_module.context.preferences.filepaths.save_version = 0
    bpy_module.ops.wm.save_as_mainfile(filepath=str(folder / "heads.blend"), check_existing=False)
    bpy_module.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    (folder / "out").mkdir()
    return folder


def write_job(folder: Path, tasks: list[dict], name: str = "job.json") -> Path:
    path = folder / name
    path.write_text(json.dumps({"format": "stretch-transfer-job", "version": 1, "tasks": tasks}))
    return path


THREE_TASKS = [
    {"name": "hero", "scene": "heads.blend", "source": "Base", "target": "Hero",
     "all_keys": True, "output": "out/hero.blend"},
    {"name": "villain", "scene": "heads.blend", "source": "Base", "target": ["Villain"],
     "key": ["Smile"], "quality": "fast", "output": "out/villain.blend"},
    # Reads the first task's output: its keys are the ones transferred onto Hero.
    {"name": "sidekick", "after": ["hero"], "scene": "out/hero.blend", "source": "Hero",
     "target": "Sidekick", "all_keys": True, "output": "out/sidekick.blend"},
]  # fmt: skip


def without_times(value):
    """A report with its timings (which differ from run to run) left out."""
    if isinstance(value, dict):
        return {k: without_times(v) for k, v in value.items() if k not in DIFFERS_BETWEEN_RUNS}
    if isinstance(value, list):
        return [without_times(v) for v in value]
    return value


def test_a_job_runs_every_task_in_order_each_with_its_report(job_folder, bpy_module):
    job = write_job(job_folder, THREE_TASKS)
    succeeded(run_batch("--job", job, "--task", "all"))
    objects = open_blend(bpy_module, job_folder / "out" / "hero.blend")
    assert key_names(objects["Hero"]) == ["Smile", "Puff"]
    objects = open_blend(bpy_module, job_folder / "out" / "villain.blend")
    assert key_names(objects["Villain"]) == ["Smile"]
    objects = open_blend(bpy_module, job_folder / "out" / "sidekick.blend")
    assert key_names(objects["Sidekick"]) == ["Smile", "Puff"]
    for name in ("hero", "villain", "sidekick"):
        report = json.loads((job_folder / "out" / f"{name}.json").read_text())
        assert report["status"] == "ok" and report["task"]["job_task"] == name
    assert json.loads((job_folder / "out" / "villain.json").read_text())["keys"] == 1


def test_a_task_run_twice_writes_the_same_keys_and_report(job_folder, bpy_module):
    job = write_job(job_folder, THREE_TASKS, "twice.json")
    reports, positions = [], []
    for _ in range(2):
        succeeded(run_batch("--job", job, "--task", "villain"))
        reports.append(json.loads((job_folder / "out" / "villain.json").read_text()))
        villain = open_blend(bpy_module, job_folder / "out" / "villain.blend")["Villain"]
        assert key_names(villain) == ["Smile"]  # never Smile.001
        block = villain.data.shape_keys.key_blocks["Smile"]
        positions.append([tuple(p.co) for p in block.points])
    assert positions[0] == positions[1]
    assert without_times(reports[0]) == without_times(reports[1])


def test_skip_done_skips_only_a_finished_up_to_date_task(job_folder):
    job = write_job(job_folder, THREE_TASKS, "skip.json")
    succeeded(run_batch("--job", job, "--task", "villain"))
    again = succeeded(run_batch("--job", job, "--task", "villain", "--skip-done"))
    assert "up to date: skipped" in again.stdout
    changed = [dict(task) for task in THREE_TASKS]
    changed[1]["quality"] = "balanced"  # other settings: not this task's report any more
    job = write_job(job_folder, changed, "skip.json")
    rerun = succeeded(run_batch("--job", job, "--task", "villain", "--skip-done"))
    assert "skipped" not in rerun.stdout
    (job_folder / "out" / "villain.blend").unlink()  # the output gone: not done either
    rerun = succeeded(run_batch("--job", job, "--task", "1", "--skip-done"))
    assert "skipped" not in rerun.stdout and (job_folder / "out" / "villain.blend").is_file()


def test_a_task_whose_output_was_cut_short_is_not_done_and_the_summary_says_so(job_folder):
    job = write_job(job_folder, [{**THREE_TASKS[1], "output": "out/cut.blend"}], "cut.json")
    succeeded(run_batch("--job", job, "--task", "villain"))
    output = job_folder / "out" / "cut.blend"
    output.write_bytes(output.read_bytes()[: output.stat().st_size // 2])  # a copy cut short
    summary = run_batch("--job", job, "--summary")
    assert summary.returncode != 0 and "villain: out of date" in summary.stdout, summary.stdout
    rerun = succeeded(run_batch("--job", job, "--task", "villain", "--skip-done"))
    assert "skipped" not in rerun.stdout
    assert "villain: ok" in succeeded(run_batch("--job", job, "--summary")).stdout


# Changes the task's scene while the task runs (as an upstream task rewriting it would): when
# the .blend is about to be saved, long after the scene was read.
CHANGING_DRIVER = """
import os, runpy, shutil, sys, tempfile
real = tempfile.mkstemp
def changing(*args, **kwargs):
    if str(kwargs.get("suffix", "")).endswith(".partial.blend"):
        shutil.copyfile(os.environ["CHANGED"], os.environ["SCENE"])
    return real(*args, **kwargs)
tempfile.mkstemp = changing
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def test_skip_done_reruns_a_task_whose_scene_changed_after_it_was_read(
    job_folder, bpy_module, tmp_path
):
    scene, changed = job_folder / "upstream.blend", tmp_path / "changed.blend"
    shutil.copyfile(job_folder / "heads.blend", scene)
    bpy_module.ops.wm.open_mainfile(filepath=str(scene), load_ui=False)
    bpy_module.data.objects["Villain"].location.x += 1.0  # what the upstream task changes
    bpy_module.ops.wm.save_as_mainfile(filepath=str(changed), check_existing=False, copy=True)
    task = {**THREE_TASKS[1], "scene": "upstream.blend", "output": "out/upstream.blend"}
    job = write_job(job_folder, [task], "upstream.json")
    driver = tmp_path / "changing.py"
    driver.write_text(CHANGING_DRIVER)
    env = {**os.environ, "CHANGED": str(changed), "SCENE": str(scene)}
    succeeded(subprocess.run(
        [sys.executable, str(driver), str(BATCH), "--job", str(job), "--task", "villain"],
        capture_output=True, text=True, timeout=600, env=env,
    ))  # fmt: skip
    rerun = succeeded(run_batch("--job", job, "--task", "villain", "--skip-done"))
    assert "skipped" not in rerun.stdout  # its output was made from the scene before
    again = succeeded(run_batch("--job", job, "--task", "villain", "--skip-done"))
    assert "up to date: skipped" in again.stdout


def test_a_task_is_run_from_its_fields_so_a_name_starting_with_a_dash_is_a_name(
    job_folder, bpy_module
):
    scene = job_folder / "dashed.blend"
    bpy_module.ops.wm.open_mainfile(filepath=str(job_folder / "heads.blend"), load_ui=False)
    bpy_module.data.objects["Villain"].name = "-Villain"
    bpy_module.ops.wm.save_as_mainfile(filepath=str(scene), check_existing=False, copy=True)
    task = {**THREE_TASKS[1], "name": "dashed", "scene": "dashed.blend", "target": "-Villain",
            "pin_group": "-lips", "output": "out/dashed.blend"}  # fmt: skip
    result = run_batch("--job", write_job(job_folder, [task], "dashed.json"), "--task", "dashed")
    # The target is found by its name, and the pin group is read as a name too: it is missing.
    assert result.returncode == 3, result.stdout + result.stderr
    assert any("-lips" in line for line in error_lines(result)), result.stderr
    del task["pin_group"]
    succeeded(run_batch("--job", write_job(job_folder, [task], "dashed.json"), "--task", "dashed"))
    assert key_names(open_blend(bpy_module, job_folder / "out" / "dashed.blend")["-Villain"]) == [
        "Smile"
    ]


def test_the_summary_lists_failures_and_a_task_after_a_failure_is_not_run(job_folder):
    tasks = [dict(task) for task in THREE_TASKS]
    tasks[0]["source"] = "Nobody"  # no such object: the task fails with exit code 3
    for task in tasks:
        task["output"] = task["output"].replace("out/", "out/failing-")
    tasks[2]["scene"] = "out/failing-hero.blend"
    job = write_job(job_folder, tasks, "failing.json")
    result = run_batch("--job", job, "--task", "all")
    assert result.returncode == 3, result.stderr
    assert any("'sidekick' not run" in line for line in error_lines(result))
    assert (job_folder / "out" / "failing-villain.blend").is_file()  # the others still ran
    summary_file = job_folder / "out" / "summary.json"
    result = run_batch("--job", job, "--summary", "--report", summary_file)
    assert result.returncode == 3
    summary = json.loads(summary_file.read_text())
    assert summary["failures"] == ["hero", "sidekick"] and summary["ok"] == 1
    statuses = {t["name"]: t["status"] for t in summary["tasks"]}
    assert statuses == {"hero": "failed", "villain": "ok", "sidekick": "not run"}


@pytest.mark.parametrize(
    "job, message",
    [
        ({"format": "stretch-transfer-job", "version": 2, "tasks": []}, "version 2"),
        ({"format": "something-else", "version": 1, "tasks": []}, "format"),
        ({"format": "stretch-transfer-job", "version": 1, "tasks": []}, "non-empty list"),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "colour": "red"}]},
            "unknown field 'colour'",
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [THREE_TASKS[0], {**THREE_TASKS[1], "name": "hero"}]},
            "two tasks are named 'hero'",
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "after": ["villain"]},
                       {**THREE_TASKS[1], "after": ["hero"]}]},
            "circle",
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "ratio": "0.5"}]},
            '"ratio" must be a number',
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "replace": False}]},
            '"replace": false',
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [THREE_TASKS[0], {**THREE_TASKS[1], "output": "out/hero.blend"}]},
            "both write",
        ),
        (  # its report defaults to the output with .json: bad.json, the job file itself
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "output": "bad.blend"}]},
            "is the job file",
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [THREE_TASKS[0], {**THREE_TASKS[1], "report": "heads.blend"}]},
            "is the scene of task 'hero'",
        ),
        (
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "report": "out/hero.txt"}]},
            "not a .json file",
        ),
        (  # both would write out/shot.Hero.pc2 (and out2's shot.blend would play it)
            {"format": "stretch-transfer-job", "version": 1,
             "tasks": [{**THREE_TASKS[0], "frames": [1, 2], "output": "out/shot.blend"},
                       {**THREE_TASKS[1], "frames": [1, 2], "output": "out2/shot.blend",
                        "cache_dir": "out"}]},
            "both write point caches",
        ),
    ],
)  # fmt: skip
def test_a_bad_job_file_is_refused_with_its_problem_and_nothing_runs(job_folder, job, message):
    path = job_folder / "bad.json"
    path.write_text(json.dumps(job))
    before = sorted(p.name for p in (job_folder / "out").iterdir())
    result = run_batch("--job", path, "--task", "all")
    assert result.returncode == 2
    assert any(message in line for line in error_lines(result)), result.stderr
    assert sorted(p.name for p in (job_folder / "out").iterdir()) == before


def test_job_usage_errors(job_folder):
    job = write_job(job_folder, THREE_TASKS, "usage.json")
    cases = [
        (("--job", job, "--task", "all", "--source", "Base"), "not --source"),
        (("--job", job), "needs --task"),
        (("--job", job, "--task", "7"), "no task 7"),
        (("--job", job, "--task", "nobody"), "no task named 'nobody'"),
        (("--task", "all", "--source", "Base"), "--task goes with --job"),
        (("--job", job, "--task", "all", "--report", "x.json"), "--report goes with --summary"),
        (("--job", job, "--summary", "--report", job), "is the job file"),
        (
            ("--job", job, "--summary", "--report", job_folder / "out" / "hero.json"),
            "is the report of task 'hero'",
        ),
    ]
    for arguments, message in cases:
        result = run_batch(*arguments)
        assert result.returncode == 2, (arguments, result.stderr)
        assert any(message in line for line in error_lines(result)), (arguments, result.stderr)
    missing = run_batch("--job", job_folder / "nowhere.json", "--task", "all")
    assert missing.returncode == 3 and any("no job file" in line for line in error_lines(missing))


def key_positions(bpy, path: Path) -> dict:
    """Every key's points of every object in a .blend file, by object and key name."""
    objects = open_blend(bpy, path)
    out = {}
    for ob in objects:
        keys = ob.data.shape_keys if ob.type == "MESH" else None
        for block in [] if keys is None else keys.key_blocks:
            out[(ob.name, block.name)] = [tuple(p.co) for p in block.points]
    return out


def test_every_task_at_once_in_processes_writes_what_one_at_a_time_writes(job_folder, bpy_module):
    """--task all --workers 2: tasks in processes of their own, "after" waited for."""
    written = {}
    for workers in ("1", "2"):
        tasks = [dict(task) for task in THREE_TASKS]
        for task in tasks:
            task["output"] = task["output"].replace("out/", f"out/w{workers}-")
        tasks[2]["scene"] = f"out/w{workers}-hero.blend"
        job = write_job(job_folder, tasks, f"workers{workers}.json")
        result = succeeded(run_batch("--job", job, "--task", "all", "--workers", workers))
        assert ("in task process" in result.stdout) == (workers == "2")
        assert "in task process 3" not in result.stdout  # two processes ran the three tasks
        written[workers] = {
            name: key_positions(bpy_module, job_folder / "out" / f"w{workers}-{name}.blend")
            for name in ("hero", "villain", "sidekick")
        }
    assert written["1"] == written["2"]
    assert written["2"]["sidekick"][("Sidekick", "Puff")]  # the task after "hero" ran


def test_keys_solved_on_two_workers_equal_those_solved_on_one(job_folder, bpy_module):
    """--workers 2: this process and a worker process solve the keys, bitwise as one does."""
    scene = job_folder / "heads.blend"
    outputs = {}
    for workers in ("1", "2"):
        out = job_folder / "out" / f"workers{workers}.blend"
        arguments = ("--source", "Base", "--target", "Hero", "Villain", "Sidekick")
        succeeded(run_batch(scene, *arguments, "--all-keys", "--workers", workers, "--output", out))
        outputs[workers] = key_positions(bpy_module, out)
    # The source's Basis and two keys, and each target's Basis and two transferred keys.
    assert len(outputs["1"]) == 12 and outputs["1"] == outputs["2"]


def test_blenders_own_command_runs_a_task_in_the_blender_it_is_installed_in(
    job_folder, extension, bpy_module
):
    """``blender --command stretch_transfer ARGS``: the extension registers the command (what a
    farm's workers run); its callback is batch.py in the running Blender."""
    assert extension._command is not None  # bpy.utils.register_cli_command's handle
    tasks = [dict(THREE_TASKS[1], output="out/command-villain.blend")]
    job = write_job(job_folder, tasks, "command.json")
    code = extension.command_line.program.command(
        ["--job", str(job), "--task", "villain", "--quiet"]
    )
    assert code == 0
    objects = open_blend(bpy_module, job_folder / "out" / "command-villain.blend")
    assert key_names(objects["Villain"]) == ["Smile"]
    assert (
        extension.command_line.program.command(["--job", str(job), "--task", "nobody", "--quiet"])
        == 2
    )


def test_a_tasks_landmarks_are_written_as_the_groups_a_command_lines_file_writes(
    job_folder, bpy_module
):
    marks = {"Villain": {"Chin": {"source": [3, 9], "target": [3, 9]}}}
    task = {**THREE_TASKS[1], "name": "marked", "landmarks": marks, "output": "out/marked.blend"}
    succeeded(run_batch("--job", write_job(job_folder, [task], "marked.json"), "--task", "marked"))
    objects = open_blend(bpy_module, job_folder / "out" / "marked.blend")
    for ob in (objects["Base"], objects["Villain"]):
        group = ob.vertex_groups["LandmarkChin"]
        members = [v.index for v in ob.data.vertices if group.index in [g.group for g in v.groups]]
        assert members == [3, 9]
    task["landmarks"] = {"Villain": {"Chin": {"source": [3], "target": [5000]}}}
    result = run_batch("--job", write_job(job_folder, [task], "marked.json"), "--task", "marked")
    assert result.returncode == 2, result.stdout + result.stderr
    assert "'Villain' has vertices 0 to" in error_lines(result)[0]
