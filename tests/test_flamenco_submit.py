# SPDX-License-Identifier: GPL-3.0-or-later
"""flamenco/submit_job.py without a Manager: the job file's checks and the job it would submit.

What the Manager does with that job is tests/test_flamenco_farm.py's part.
"""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

import pytest

from flamenco import submit_job  # the repository's root is on sys.path (tests/conftest.py)


def write_job(folder: Path, tasks, **fields) -> Path:
    job = {"format": "stretch-transfer-job", "version": 1, "tasks": tasks, **fields}
    path = folder / "heads.json"
    path.write_text(json.dumps(job), encoding="utf-8")
    return path


def task(name: str | None, **fields) -> dict:
    """A task batch.py would run (``name`` None: left unnamed), with ``fields`` changed."""
    named = {} if name is None else {"name": name}
    return {**named, "scene": "heads.blend", "source": "Base", "target": "Hero",
            "all_keys": True, "output": f"out/{name}.blend", **fields}  # fmt: skip


HEADS = [
    {"name": "hero", "scene": "heads.blend", "source": "Base", "target": ["Hero"],
     "all_keys": True, "output": "out/hero.blend", "report": "reports/hero.json"},
    {"scene": "heads.blend", "source": "Base", "target": ["Villain"], "key": ["Smile"],
     "output": "out\\villain.blend", "frames": "1-9", "cache_dir": "caches/villain"},
    {"name": "sidekick", "after": ["hero"], "scene": "out/hero.blend", "source": "Hero",
     "target": ["Sidekick"], "all_keys": True, "output": "sidekick.blend"},
]  # fmt: skip


def test_the_job_carries_every_tasks_name_after_list_and_output_folders(tmp_path):
    job = submit_job.build_job(write_job(tmp_path, HEADS), workers=3, skip_done=True)
    assert job["type"] == "stretch-transfer" and job["priority"] == 50
    assert job["name"] == "stretch transfer heads"
    settings = job["settings"]
    assert json.loads(settings["tasks"]) == [
        {"name": "hero", "after": [], "folders": ["out", "reports"]},
        # unnamed: named by its index; a Windows-written path counts by its folder too
        {"name": "task-1", "after": [], "folders": ["out", "caches/villain"]},
        {"name": "sidekick", "after": ["hero"], "folders": []},  # writes beside the job file
    ]
    assert settings["job_file"] == str(tmp_path / "heads.json")
    assert settings["summary_report"] == "heads.summary.json"  # beside the job file
    assert settings["output_folder"] == str(tmp_path)
    assert (settings["workers"], settings["skip_done"], settings["batch_script"]) == (3, True, "")


def test_the_output_folder_is_the_one_holding_all_outputs(tmp_path):
    tasks = [task(n, output=f"shots/sh010/{n}.blend") for n in ("a", "b")]
    job = submit_job.build_job(write_job(tmp_path, tasks), summary_report=None)
    assert job["settings"]["output_folder"] == str(tmp_path / "shots" / "sh010")
    assert job["settings"]["summary_report"] == ""  # no summary task
    job = submit_job.build_job(write_job(tmp_path, tasks), summary_report=tmp_path / "s.json")
    assert job["settings"]["summary_report"] == str(tmp_path / "s.json")
    assert job["settings"]["output_folder"] == str(tmp_path)


def test_a_relative_job_file_is_taken_from_the_current_folder(tmp_path, monkeypatch):
    write_job(tmp_path, HEADS)
    monkeypatch.chdir(tmp_path)
    settings = submit_job.build_job("heads.json")["settings"]
    assert settings["job_file"] == str(tmp_path / "heads.json")


# What batch.py refuses, the submitter refuses with the same line (command_line/job_files.py).
BAD_JOBS = {
    "unknown after": ([task("a", after=["b"])], "task 'a' comes after 'b', which no task is"),
    "cycle": (
        [task("a", after=["c"]), task("b", after=["a"]), task("c", after=["b"])],
        "circle",
    ),
    "waits for itself": ([task("a", after=["a"])], "comes after itself"),
    "same name twice": ([task("a"), task("a", output="out/b.blend")], "two tasks are named 'a'"),
    "default name taken": (
        [task("task-1"), task(None, output="out/b.blend")],
        "two tasks are named 'task-1'",
    ),
    "after not a name": ([task("a"), task("b", after=3)], '"after" must be a task name'),
    "empty name": ([task(" ")], '"name" must be a non-empty string'),
    "output not a path": ([task("a", output=3)], '"output" must be a non-empty string'),
    "no scene": ([{k: v for k, v in task("a").items() if k != "scene"}], '"scene" is required'),
    "an unknown field": ([task("a", colour="red")], "unknown field 'colour'"),
    "frames backwards": ([task("a", frames="3-1")], "comes before the first"),
    "no tasks": ([], 'expected "tasks": a non-empty list'),
    "task not an object": ([["a"]], "task 0: expected an object"),
}


@pytest.mark.parametrize("case", BAD_JOBS, ids=list(BAD_JOBS))
def test_a_job_that_could_not_run_is_refused_before_it_is_sent(case, tmp_path):
    tasks, message = BAD_JOBS[case]
    with pytest.raises(submit_job.JobFileError, match=message.replace("(", r"\(")):
        submit_job.build_job(write_job(tmp_path, tasks))


def test_other_files_than_version_1_jobs_are_refused(tmp_path, monkeypatch):
    with pytest.raises(submit_job.JobFileError, match="reads job files of version 1"):
        submit_job.build_job(write_job(tmp_path, HEADS, version=2))
    with pytest.raises(submit_job.JobFileError, match='expected "format": "stretch-transfer-job"'):
        submit_job.build_job(write_job(tmp_path, HEADS, format="something-else"))
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(submit_job.JobFileError, match=r"broken\.json: not JSON"):
        submit_job.build_job(tmp_path / "broken.json")
    with pytest.raises(submit_job.JobFileError, match="no job file"):
        submit_job.build_job(tmp_path / "missing.json")
    # As outside Blender (another test may have left a .blend open in the bpy module):
    monkeypatch.delitem(sys.modules, "bpy", raising=False)
    with pytest.raises(submit_job.JobFileError, match="relative to the open blend file"):
        submit_job.build_job("//heads.json")
    with pytest.raises(submit_job.JobFileError, match="workers"):
        submit_job.build_job(write_job(tmp_path, HEADS), workers=-1)


def test_the_command_line_prints_the_job_or_says_why_not(tmp_path, capsys):
    job_file = write_job(tmp_path, HEADS)
    assert submit_job.main([str(job_file), "--dry-run", "--no-summary", "--priority", "70"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["priority"] == 70 and printed["settings"]["summary_report"] == ""

    assert submit_job.main([str(tmp_path / "missing.json"), "--dry-run"]) == 2
    assert "submit_job: error: no job file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        submit_job.main([str(job_file)])  # nowhere to send it
    assert usage.value.code == 2 and "--manager is required" in capsys.readouterr().err


def test_a_manager_that_does_not_answer_is_exit_code_3(tmp_path, capsys):
    with socket.socket() as probe:  # a loopback port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    job_file = write_job(tmp_path, HEADS)
    assert submit_job.main([str(job_file), "--manager", f"127.0.0.1:{port}"]) == 3
    assert f"cannot reach the Manager at http://127.0.0.1:{port}" in capsys.readouterr().err


def test_manager_urls_are_written_one_way():
    for given in ("farm:8080", "http://farm:8080", "http://farm:8080/", " farm:8080/ "):
        assert submit_job.manager_url(given) == "http://farm:8080"
    assert submit_job.manager_url("https://farm.example/") == "https://farm.example"


@pytest.mark.blender
def test_from_blender_the_module_ships_with_the_extension_and_reads_blend_relative_paths(
    bpy_clean, extension, tmp_path
):
    """As from Blender's Python console: the installed extension's copy, a //-path."""
    import importlib

    shipped = importlib.import_module(f"{extension.__name__}.flamenco.submit_job")
    job_file = write_job(tmp_path, HEADS)
    bpy_clean.context.preferences.filepaths.save_version = 0
    bpy_clean.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"), check_existing=False)
    job = shipped.build_job("//heads.json")
    assert job["settings"]["job_file"] == str(job_file)
