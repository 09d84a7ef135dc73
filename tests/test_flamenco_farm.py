# SPDX-License-Identifier: GPL-3.0-or-later
"""The stretch-transfer job type on a real Flamenco farm: a Manager and a Worker on loopback.

Flamenco 3.9-beta1 is built from ../shared/vendor/flamenco/ by scripts/build_flamenco.py into a
cache outside the checkout (about 1.5 to 3 minutes the first time, nothing after). Without a Go
toolchain these tests skip; under CI a failed build fails them. The Manager's ``blender``
variable names tests/blender_standin.py, which runs Blender's command line through the bpy
module. Every Manager and Worker is stopped through its process id when a test ends, however
it ends (the ``start_farm`` fixture's finalizer).

- The job type compiles a job file into one task per entry, with the ``after`` dependencies and
  a summary task after all of them (the Manager alone, jobs submitted paused).
- The plumbing: the Worker runs each task's command line, a task after the tasks it waits for;
  a failed task fails the job on a one-Worker farm, and requeueing the job runs only what had
  not finished (the stand-in records the calls instead of running batch.py).
- End to end: the farm writes what ``batch.py --job FILE --task all`` writes locally, key for
  key, bit for bit, report for report. It needs batch.py's ``--job`` (issue #12, part 2) and
  skips, naming it, until batch.py has it.

Marked ``farm`` and ``slow``: ``-m "not farm"`` (or ``make test-fast``'s ``not slow``) leaves
them out.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import build_flamenco  # scripts/, on sys.path through conftest.py
import numpy as np
import pytest
from flamenco_farm import FlamencoFarm, write_blender_standin

from flamenco import submit_job

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.farm, pytest.mark.slow]

BATCH = ROOT / "batch.py"
JOB_TIMEOUT_SECONDS = 300.0
# The example job: three targets, the third one's scene is the first one's output.
JOB_TASKS = [
    {"name": "hero", "scene": "heads.blend", "source": "Base", "target": ["Hero"],
     "all_keys": True, "replace": True, "output": "out/hero.blend", "report": "out/hero.json"},
    {"name": "villain", "scene": "heads.blend", "source": "Base", "target": ["Villain"],
     "key": ["Smile", "Blink"], "quality": "fast", "output": "out/villain.blend"},
    {"name": "sidekick-from-hero", "after": ["hero"], "scene": "out/hero.blend",
     "source": "Hero", "target": ["Sidekick"], "all_keys": True, "output": "out/sidekick.blend"},
]  # fmt: skip
TASK_NAMES = [task["name"] for task in JOB_TASKS]
SUMMARY_NAME = "heads.summary.json"


# -- fixtures -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flamenco_programs() -> build_flamenco.FlamencoPrograms:
    """Flamenco's Manager and Worker, built into the cache unless they are there already."""
    if build_flamenco.find_go() is None:
        pytest.skip("no Go toolchain (`go` on PATH): the farm tests build Flamenco with it")
    try:
        return build_flamenco.ensure_flamenco()
    except build_flamenco.FlamencoBuildError as error:
        if os.environ.get("CI"):
            pytest.fail(f"Flamenco could not be built: {error}")
        pytest.skip(f"Flamenco could not be built: {error}")


@pytest.fixture
def start_farm(flamenco_programs, tmp_path, request):
    """``start_farm(worker_environment)``: a Manager running on loopback; every process the
    farm starts is stopped when the test ends, whichever way it ends."""

    def start(worker_environment: dict[str, str] | None = None) -> FlamencoFarm:
        root = tmp_path / "farm"
        environment = {"TMPDIR": str(root / "tmp"), **(worker_environment or {})}
        farm = FlamencoFarm(
            root=root,
            manager_program=flamenco_programs.manager,
            worker_program=flamenco_programs.worker,
            blender=write_blender_standin(root / "bin"),
            worker_environment=environment,
        )
        request.addfinalizer(farm.stop)  # before anything starts: a half-started farm stops too
        (root / "tmp").mkdir()
        farm.start_manager()
        return farm

    return start


def write_job(folder: Path, tasks: list[dict] = JOB_TASKS) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    job_file = folder / "heads.json"
    job = {"format": "stretch-transfer-job", "version": 1, "tasks": tasks}
    job_file.write_text(json.dumps(job, indent=1), encoding="utf-8")
    return job_file


def wait_for(farm: FlamencoFarm, job_id: str) -> dict:
    """The finished job; on failure or timeout, the test fails with every task's log."""
    try:
        return submit_job.wait_for_job(farm.url, job_id, timeout=JOB_TIMEOUT_SECONDS)
    except submit_job.SubmitError as error:
        pytest.fail(f"{error}\n{farm.describe_job(job_id)}")


def task_dependencies(farm: FlamencoFarm, job_id: str) -> set[tuple[str, str]]:
    """(task, task it waits for) pairs, from the Manager's database: the REST API has none."""
    database = farm.root / "manager" / "flamenco-manager.sqlite"
    with closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True)) as connection:
        rows = connection.execute(
            "SELECT t.name, d.name FROM task_dependencies td"
            " JOIN tasks t ON t.id = td.task_id JOIN tasks d ON d.id = td.dependency_id"
            " JOIN jobs j ON j.id = t.job_id WHERE j.uuid = ?",
            (job_id,),
        ).fetchall()
    return set(rows)


# -- the job type ---------------------------------------------------------------------------------


def test_the_job_type_makes_a_task_per_entry_with_its_dependencies(start_farm):
    farm = start_farm()
    job_file = write_job(farm.shared / "heads")
    job_type = farm.api("GET", "/api/v3/jobs/type/stretch-transfer")
    assert job_type["label"] == "Stretch Transfer"

    body = submit_job.build_job(job_file, workers=2, skip_done=True)
    # The submitter fills every setting the job type declares, and no other.
    assert set(body["settings"]) == {setting["key"] for setting in job_type["settings"]}
    job = farm.api("POST", "/api/v3/jobs", {**body, "initial_status": "paused"})
    tasks = farm.tasks(job["id"])
    assert [task["name"] for task in tasks] == [*TASK_NAMES, "summary"]
    assert {task["task_type"] for task in tasks} == {"blender"}
    assert task_dependencies(farm, job["id"]) == {
        ("sidekick-from-hero", "hero"),
        *(("summary", name) for name in TASK_NAMES),
    }

    commands = {task["name"]: farm.api("GET", f"/api/v3/tasks/{task['id']}")["commands"]
                for task in tasks}  # fmt: skip
    out = str(job_file.parent / "out")
    for name in TASK_NAMES:
        make_directory, blender = commands[name]
        assert make_directory == {"name": "make-directory", "parameters": {"path": out},
                                  "total_step_count": 0}  # fmt: skip
        assert blender["name"] == "blender-render"
        assert blender["parameters"] == {
            "exe": "{blender}", "exeArgs": "{blenderArgs}", "argsBefore": [], "blendfile": "",
            "args": ["--command", "stretch_transfer", "--job", str(job_file), "--task", name,
                     "--workers", "2", "--skip-done"],
        }  # fmt: skip
    summary_folder, summary = commands["summary"]
    assert summary_folder["parameters"] == {"path": str(job_file.parent)}
    assert summary["parameters"]["args"] == [
        "--command", "stretch_transfer", "--job", str(job_file),
        "--summary", "--report", str(job_file.parent / SUMMARY_NAME),
    ]  # fmt: skip

    # The fallback form: the installed batch.py through --python; no summary task.
    body = submit_job.build_job(job_file, batch_script="/opt/ext/batch.py", summary_report=None)
    job = farm.api("POST", "/api/v3/jobs", {**body, "initial_status": "paused"})
    tasks = farm.tasks(job["id"])
    assert [task["name"] for task in tasks] == TASK_NAMES
    _, blender = farm.api("GET", f"/api/v3/tasks/{tasks[0]['id']}")["commands"]
    assert blender["parameters"]["args"] == [
        "--background", "--python", "/opt/ext/batch.py", "--",
        "--job", str(job_file), "--task", "hero",
    ]  # fmt: skip


def test_the_job_type_refuses_task_lists_that_could_never_run(start_farm):
    """The job compiler checks what the submitter checks: a raw REST call skips the latter."""
    farm = start_farm()
    body = submit_job.build_job(write_job(farm.shared / "heads"))
    bad_lists = {
        '[{"name": "a", "after": ["b"]}, {"name": "b", "after": ["a"]}]': "cycle: a -> b -> a",
        '[{"name": "a", "after": ["ghost"]}]': 'comes after "ghost"',
        '[{"name": "a"}, {"name": "a"}]': 'two tasks are named "a"',
        "[]": "non-empty JSON list",
        "{not json": "not valid JSON",
    }
    for tasks, message in bad_lists.items():
        refused = {**body, "settings": {**body["settings"], "tasks": tasks}}
        with pytest.raises(submit_job.ManagerError, match=re.escape(message)):
            farm.api("POST", "/api/v3/jobs", refused)
    assert farm.api("GET", "/api/v3/jobs")["jobs"] == []


# -- the plumbing, with the stand-in recording its calls --------------------------------------


def test_tasks_run_after_their_dependencies_and_a_requeue_reruns_only_the_failed(
    start_farm, tmp_path
):
    """One Worker: a failed task fails the whole job (Flamenco hands a failed task to another
    Worker, and there is none). Requeueing the job runs the failed and canceled tasks only."""
    record = tmp_path / "calls"
    record.mkdir()
    farm = start_farm({"STRETCH_TRANSFER_STANDIN_RECORD": str(record)})
    # Villain after hero here, so that one task is sure to be done when villain fails.
    tasks = [{**task, "after": ["hero"]} if task["name"] == "villain" else task
             for task in JOB_TASKS]  # fmt: skip
    job_file = write_job(farm.shared / "heads", tasks)
    (record / "fail-villain").touch()
    job_id = submit_job.submit(job_file, farm.url)  # before the Worker: it asks at once
    farm.start_worker()

    with pytest.raises(submit_job.JobFailed):
        submit_job.wait_for_job(farm.url, job_id, timeout=JOB_TIMEOUT_SECONDS)
    first_round = {task["name"]: task["status"] for task in farm.tasks(job_id)}
    assert first_round["hero"] == "completed", farm.describe_job(job_id)
    assert first_round["villain"] == "failed", farm.describe_job(job_id)
    assert first_round["summary"] == "canceled"
    villain = next(task for task in farm.tasks(job_id) if task["name"] == "villain")
    assert "task villain fails on purpose (exit 5)" in submit_job.task_log(farm.url, villain["id"])
    assert "summary" not in [call["task"] for call in read_calls(record)]

    (record / "fail-villain").unlink()
    farm.api("POST", f"/api/v3/jobs/{job_id}/setstatus",
             {"status": "requeueing", "reason": "villain fixed"})  # fmt: skip
    wait_for(farm, job_id)

    calls = read_calls(record)
    runs = {name: [c for c in calls if c["task"] == name] for name in [*TASK_NAMES, None]}
    for name in TASK_NAMES:
        # Hero, done in the first round, is not run again; villain ran twice.
        assert len(runs[name]) == (2 if name == "villain" else 1), calls
        # What the Worker ran: the job type's command line, as Blender would get it.
        assert runs[name][-1]["argv"] == [
            "-b", "--command", "stretch_transfer", "--job", str(job_file), "--task", name,
        ]  # fmt: skip
    assert [c["failed"] for c in runs["villain"]] == [True, False]
    (summary,) = runs[None]
    assert summary["command"][1:] == [
        "--job", str(job_file), "--summary", "--report", str(job_file.parent / SUMMARY_NAME),
    ]  # fmt: skip
    last_hero = runs["hero"][-1]
    assert runs["sidekick-from-hero"][-1]["started"] >= last_hero["finished"]
    assert summary["started"] >= max(c["finished"] for c in calls if c is not summary)
    assert (job_file.parent / "out").is_dir()  # made by the tasks' make-directory commands


def read_calls(record: Path) -> list[dict]:
    path = record / "calls.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines()]


# -- end to end -----------------------------------------------------------------------------------


def missing_job_support() -> str | None:
    """Why batch.py cannot run job files yet, or None when it can."""
    result = subprocess.run(
        [sys.executable, str(BATCH), "--help"], capture_output=True, text=True, timeout=120
    )
    missing = [option for option in ("--job", "--task", "--summary") if option not in result.stdout]
    if not missing:
        return None
    return (
        f"batch.py --help has no {', '.join(missing)} yet (issue #12 part 2): the farm runs "
        "`batch.py --job FILE --task N` and compares with `--task all`"
    )


def build_heads_scene(bpy, scenes, path: Path) -> None:
    """Suzanne with three shape keys, and three re-sculpted Suzannes to transfer them to."""
    base = scenes.suzanne("Base")
    rest = scenes.positions(base)
    centre = rest.mean(axis=0)
    scenes.add_shape_key(base, "Smile", scenes.smooth_deformation(rest))
    scenes.add_shape_key(base, "Blink", scenes.smooth_deformation(rest, -0.2), value=0.25)
    scenes.add_shape_key(base, "Puff", centre + (rest - centre) * 1.06)
    for name, amount in (("Hero", 0.15), ("Villain", -0.1), ("Sidekick", 0.25)):
        target = scenes.copy_object(base, name)
        scenes.set_positions(target, scenes.resculpt(rest, amount))
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)


def meshes_of(bpy, path: Path) -> dict[str, dict]:
    """Every mesh of a .blend: its vertices and its shape keys in order, as raw float32."""
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    meshes = {}
    for ob in bpy.data.objects:
        if ob.type != "MESH":
            continue
        vertices = np.empty(len(ob.data.vertices) * 3, dtype=np.float32)
        ob.data.vertices.foreach_get("co", vertices)
        keys = []
        for key in ob.data.shape_keys.key_blocks if ob.data.shape_keys else []:
            points = np.empty(len(key.points) * 3, dtype=np.float32)
            key.points.foreach_get("co", points)
            keys.append({
                "name": key.name, "value": key.value, "range": (key.slider_min, key.slider_max),
                "mute": key.mute, "vertex_group": key.vertex_group,
                "relative_key": key.relative_key.name, "points": points,
            })  # fmt: skip
        meshes[ob.name] = {"vertices": vertices, "keys": keys}
    return meshes


def assert_same_meshes(farm: dict[str, dict], local: dict[str, dict], what: str) -> None:
    assert sorted(farm) == sorted(local), what
    for name in farm:
        farm_keys, local_keys = farm[name]["keys"], local[name]["keys"]
        assert [k["name"] for k in farm_keys] == [k["name"] for k in local_keys], (what, name)
        assert np.array_equal(farm[name]["vertices"], local[name]["vertices"]), (what, name)
        for farm_key, local_key in zip(farm_keys, local_keys, strict=True):
            label = (what, name, farm_key["name"])
            assert np.array_equal(farm_key.pop("points"), local_key.pop("points")), label
            assert farm_key == local_key, label


# Report fields that differ between two runs of the same task: times and speeds (docs/batch.md:
# "seconds", "solve_seconds", "keys_per_second", "frames_per_second") and, should the job
# reports carry them, clock times, hosts and process ids. Paths are compared relative to the
# job's folder: the farm's and the local run's folders differ, nothing below them may. A task's
# record of its input's contents ("inputs") differs where the input is an earlier task's
# output: Blender writes its memory addresses into a .blend, so two saves of the same scene
# differ in bytes (the keys and positions, compared above, do not); for the same reason a
# record of the files a task wrote ("outputs") keeps their names only.
VOLATILE_FIELD = re.compile(
    r"seconds$|per_second$|^(started|finished|created|time|timestamp|date|host|hostname|pid)$"
)


def comparable(value, folder: Path):
    if isinstance(value, dict):
        return {
            k: sorted(v) if k in ("inputs", "outputs") else comparable(v, folder)
            for k, v in value.items()
            if not VOLATILE_FIELD.search(k)
        }
    if isinstance(value, list):
        return [comparable(item, folder) for item in value]
    if isinstance(value, str):
        for spelling in {str(folder.resolve()), str(folder)}:
            value = value.replace(spelling, "<job folder>")
    return value


# Decided while collecting, so that a skip comes before the fixtures build Flamenco.
MISSING_JOB_SUPPORT = missing_job_support()


@pytest.mark.blender
@pytest.mark.skipif(MISSING_JOB_SUPPORT is not None, reason=str(MISSING_JOB_SUPPORT))
def test_the_farm_writes_what_task_all_writes(bpy_module, scenes, start_farm, tmp_path):
    scene = tmp_path / "heads.blend"
    build_heads_scene(bpy_module, scenes, scene)

    user = tmp_path / "blender-user"  # Blender's user folder for the Worker's runs
    user.mkdir()
    farm = start_farm({"BLENDER_USER_RESOURCES": str(user)})
    farm_job = write_job(farm.shared / "heads")
    local_job = write_job(tmp_path / "local")
    for job in (farm_job, local_job):
        shutil.copy2(scene, job.parent / "heads.blend")
    (local_job.parent / "out").mkdir()  # on the farm, the tasks' make-directory commands do it
    job_id = submit_job.submit(farm_job, farm.url)  # before the Worker: it asks at once
    farm.start_worker()
    wait_for(farm, job_id)

    environment = {**os.environ, "BLENDER_USER_RESOURCES": str(user), "TMPDIR": str(tmp_path)}
    local_summary = local_job.parent / SUMMARY_NAME
    for arguments in (["--task", "all"], ["--summary", "--report", str(local_summary)]):
        local = subprocess.run(
            [sys.executable, str(BATCH), "--job", str(local_job), *arguments],
            capture_output=True, text=True, timeout=JOB_TIMEOUT_SECONDS, env=environment,
            cwd=local_job.parent,
        )  # fmt: skip
        assert local.returncode == 0, local.stdout + local.stderr

    farm_out, local_out = farm_job.parent / "out", local_job.parent / "out"
    written = sorted(p.name for p in local_out.iterdir())
    assert {f"{name}.{kind}" for name in ("hero", "villain", "sidekick")
            for kind in ("blend", "json")} <= set(written)  # fmt: skip
    assert sorted(p.name for p in farm_out.iterdir()) == written
    assert not [name for name in written if name.startswith(".")]  # nothing half-written left

    for name in ("hero", "villain", "sidekick"):
        farm_meshes = meshes_of(bpy_module, farm_out / f"{name}.blend")
        local_meshes = meshes_of(bpy_module, local_out / f"{name}.blend")
        assert_same_meshes(farm_meshes, local_meshes, name)
        farm_report = json.loads((farm_out / f"{name}.json").read_text())
        local_report = json.loads((local_out / f"{name}.json").read_text())
        assert farm_report["status"] == "ok", farm_report
        assert comparable(farm_report, farm_job.parent) == comparable(
            local_report, local_job.parent
        ), name
    farm_summary = json.loads((farm_job.parent / SUMMARY_NAME).read_text())
    assert comparable(farm_summary, farm_job.parent) == comparable(
        json.loads(local_summary.read_text()), local_job.parent
    )

    # And what was written is the transfer asked for, not merely the same twice.
    sidekick = meshes_of(bpy_module, farm_out / "sidekick.blend")
    villain = meshes_of(bpy_module, farm_out / "villain.blend")
    hero = meshes_of(bpy_module, farm_out / "hero.blend")
    assert [k["name"] for k in hero["Hero"]["keys"]] == ["Basis", "Smile", "Blink", "Puff"]
    assert [k["name"] for k in villain["Villain"]["keys"]] == ["Basis", "Smile", "Blink"]
    assert [k["name"] for k in sidekick["Sidekick"]["keys"]] == ["Basis", "Smile", "Blink", "Puff"]
    rest = sidekick["Sidekick"]["vertices"]
    assert all(np.abs(k["points"] - rest).max() > 0.01 for k in sidekick["Sidekick"]["keys"][1:])
