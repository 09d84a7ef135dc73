# SPDX-License-Identifier: GPL-3.0-or-later
"""Job files read and checked without Blender (``job_files.py`` needs the standard library only).

Every bad job is refused at load with one line naming the task and the field, before any task
runs; tests/test_batch_jobs.py runs good ones through batch.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from command_line import job_files  # standard library only, as a farm's submitter reads it


def task(name: str, **fields) -> dict:
    return {"name": name, "scene": "heads.blend", "source": "Base", "target": "Hero",
            "all_keys": True, "output": f"out/{name}.blend", **fields}  # fmt: skip


def write(folder: Path, tasks: list, name: str = "job.json", text: str | None = None) -> Path:
    path = folder / name
    document = {"format": job_files.JOB_FORMAT, "version": job_files.JOB_VERSION, "tasks": tasks}
    path.write_text(text if text is not None else json.dumps(document))
    return path


def refused(path: Path) -> str:
    with pytest.raises(job_files.JobError) as caught:
        job_files.load_job(path)
    return str(caught.value)


BAD_JOBS = {  # tasks, what the one line says
    "name starting with -": ([task("-v")], 'not starting with "-"'),
    "name a number": ([task("12")], "not a number"),
    "name a superscript digit": ([task("²")], "not a number"),
    "frames backwards": ([task("a", frames="3-1")], "comes before the first"),
    "frames not a range": ([task("a", frames="1..4")], '"frames" must be'),
    "frames true": ([task("a", frames=True)], '"frames" must be'),
    "a method misspelled": ([task("a", method="strech")], '"method" must be one of stretch'),
    "a switch given as text": ([task("a", bending="no")], '"bending" must be true or false'),
    "report defaults onto the job file": ([task("a", output="job.blend")], "is the job file"),
    "report over another task's scene": (
        [task("a"), task("b", report="heads.blend")],
        "is the scene of task 'a'",
    ),
    "report not JSON": ([task("a", report="out/a.log")], "not a .json file"),
    "reads an output without after": (
        [task("hero"), task("side", scene="out/hero.blend")],
        "add \"after\": [\"hero\"]",
    ),
    "shared point caches": (
        [task("a", frames="1-2", output="out/shot.blend"),
         task("b", frames="1-2", output="other/shot.blend", cache_dir="out")],
        "both write point caches named 'shot.*.pc2'",
    ),
    "landmarks not a table": ([task("a", landmarks=[[0], [1]])], '"landmarks" must be {"TARGET"'),
    "landmarks for another target": (
        [task("a", landmarks={"Villain": {"Chin": {"source": [0], "target": [1]}}})],
        "\"landmarks\": 'Villain' is not a target of this run (Hero)",
    ),
    "a landmark index negative": (
        [task("a", landmarks={"Hero": {"Chin": {"source": [-1], "target": [1]}}})],
        "landmark 'Chin': source must be a non-empty list of vertex indices",
    ),
    "a landmark without its target side": (
        [task("a", landmarks={"Hero": {"Chin": {"source": [0]}}})],
        "landmark 'Chin': expected {\"source\": [INDICES], \"target\": [INDICES]}",
    ),
    "one landmark, two features of the source": (
        [task("a", target=["Hero", "Hero2"],
              landmarks={"Hero": {"Chin": {"source": [0], "target": [1]}},
                         "Hero2": {"Chin": {"source": [5], "target": [1]}}})],
        "landmark 'Chin' names other source vertices for 'Hero2'",
    ),
}  # fmt: skip


def test_good_landmarks_load_and_read_the_same_from_a_command_line_file(tmp_path):
    marks = {"Hero": {"Chin": {"source": [3, 4], "target": [7]}}}
    job = job_files.load_job(write(tmp_path, [task("a", landmarks=marks)]))
    assert job.tasks[0].fields["landmarks"] == marks
    from command_line.arguments import parse_arguments

    path = tmp_path / "marks.json"
    path.write_text(json.dumps(marks))
    given = ["heads.blend", "--source", "Base", "--target", "Hero", "--all-keys"]
    args = parse_arguments([*given, "--output", "o.blend", "--landmarks", str(path)])
    assert args.landmarks == marks
    path.write_text('{"Hero": {"Chin": {"source": [3], "target": [7]}, "Chin": {}}}')
    from command_line.exit_codes import BatchError

    with pytest.raises(BatchError, match='the field "Chin" is given twice'):
        parse_arguments([*given, "--output", "o.blend", "--landmarks", str(path)])


@pytest.mark.parametrize("case", BAD_JOBS, ids=list(BAD_JOBS))
def test_a_bad_job_is_refused_at_load_naming_the_task_and_field(case, tmp_path):
    tasks, message = BAD_JOBS[case]
    line = refused(write(tmp_path, tasks))
    assert message in line and "\n" not in line, line
    assert line.startswith("job.json: task"), line


def test_a_field_given_twice_is_refused(tmp_path):
    text = (
        '{"format": "stretch-transfer-job", "version": 1, "tasks": [{"name": "a", '
        '"scene": "heads.blend", "source": "Base", "target": "Hero", "all_keys": true, '
        '"ratio": 0.5, "ratio": 1.5, "output": "out/a.blend"}]}'
    )
    assert '"ratio" is given twice' in refused(write(tmp_path, [], text=text))


def test_a_task_reading_an_output_through_a_chain_of_afters_is_accepted(tmp_path):
    tasks = [task("hero"), task("mid", after="hero"),
             task("side", scene="out/hero.blend", after=["mid"])]  # fmt: skip
    job = job_files.load_job(write(tmp_path, tasks))
    assert [t.name for t in job.in_order()] == ["hero", "mid", "side"]


@pytest.mark.parametrize(
    ("value", "expected"),
    [("1-48", (1, 48)), (" 7 ", (7, 7)), ("-5--1", (-5, -1)), ("-5", (-5, -5)), (3, (3, 3)),
     ([2, 9], (2, 9))],
)  # fmt: skip
def test_frames_read_the_same_from_a_command_line_and_a_job(value, expected, tmp_path):
    assert job_files.frame_range(value) == expected
    job = job_files.load_job(write(tmp_path, [task("a", frames=value)]))  # accepted at load
    assert job_files.frame_range(job.tasks[0].fields["frames"]) == expected


def test_a_task_selector_that_is_no_index_is_looked_up_as_a_name(tmp_path):
    job = job_files.load_job(write(tmp_path, [task("a"), task("b")]))
    assert job.task("1").name == "b" and job.task("a").name == "a"
    for selector in ("²", "7", "-1"):
        with pytest.raises(job_files.JobError):
            job.task(selector)


def test_done_means_the_outputs_are_as_written_and_the_scene_as_read(tmp_path):
    (tmp_path / "heads.blend").write_bytes(b"scene")
    (tmp_path / "out").mkdir()
    job = job_files.load_job(write(tmp_path, [task("a")]))
    (a,) = job.tasks
    a.output.write_bytes(b"the output")
    record = job_files.task_record(a, job_files.file_digest(a.scene), [a.output])
    a.report.write_text(json.dumps({"status": "ok", "task": record}))
    assert job_files.why_not_done(a) is None
    a.output.write_bytes(b"the outp")  # cut short
    assert "is not the file it wrote" in job_files.why_not_done(a)
    a.output.write_bytes(b"the output")
    (tmp_path / "heads.blend").write_bytes(b"scene, rewritten upstream")
    assert "changed since it was read" in job_files.why_not_done(a)
    summary = job_files.summary(job)["tasks"][0]
    assert summary["status"] == "out of date" and not summary["up_to_date"]


# batch.py with no bpy module to import (as a plain Python without Blender).
WITHOUT_BLENDER = """
import runpy, sys
class NoBpy:
    def find_spec(self, name, path=None, target=None):
        if name == "bpy":
            raise ImportError("no bpy here")
sys.meta_path.insert(0, NoBpy())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def run_without_blender(*arguments) -> subprocess.CompletedProcess:
    batch = Path(__file__).resolve().parents[1] / "batch.py"
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_BLENDER, str(batch), *map(str, arguments)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


def test_help_and_a_bad_job_file_are_answered_without_blender(tmp_path):
    shown = run_without_blender("--help")
    assert shown.returncode == 0, shown.stderr
    text = " ".join(shown.stdout.split())  # argparse wraps its lines
    assert "--ratio R" in text and "balanced (tolerance 3e-6, at most 1000 iterations)" in text
    bad = write(tmp_path, [task("a", method="strech")])
    refused = run_without_blender("--job", bad, "--task", "all")
    assert refused.returncode == 2 and '"method" must be one of' in refused.stderr, refused.stderr
    missing = run_without_blender("--job", tmp_path / "nowhere.json", "--task", "all")
    assert missing.returncode == 3 and "no job file" in missing.stderr
    good = write(tmp_path, [task("a")], "good.json")
    needs_blender = run_without_blender("--job", good, "--task", "a")
    assert needs_blender.returncode == 2 and "no bpy module" in needs_blender.stderr
