# SPDX-License-Identifier: GPL-3.0-or-later
"""Job files: many batch runs described in one JSON file, for a farm or for every core.

A job file lists tasks; each task is one ``batch.py`` run, written with ``batch.py``'s own long
option names (``_`` for ``-``), plus a ``name`` and the names of the tasks it comes ``after``
(those whose outputs it reads)::

    {
      "format": "stretch-transfer-job",
      "version": 1,
      "tasks": [
        {"name": "hero", "scene": "heads.blend", "source": "Base", "target": ["Hero"],
         "all_keys": true, "output": "out/hero.blend"},
        {"name": "villain", "scene": "heads.blend", "source": "Base", "target": "Villain",
         "key": ["Smile", "Blink"], "quality": "fast", "output": "out/villain.blend"},
        {"name": "sidekick", "after": ["hero"], "scene": "out/hero.blend", "source": "Hero",
         "target": "Sidekick", "all_keys": true, "output": "out/sidekick.blend"}
      ]
    }

Relative paths are relative to the job file's folder, so a job on shared storage means the
same files on every machine. A task's report goes to its output with ``.json`` unless it names
one. Tasks always replace keys of the same names: a task run twice writes the same file, never
a ``.001`` key. docs/farm.md describes the format and the commands.

This module needs nothing but the standard library and the option table: a farm's submitter
reads job files with it, without Blender or NumPy.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# The command line's one door to the option table (the lowest module of the extension);
# arguments.py takes tolerance_text from here too.
if __package__ and "." in __package__:  # inside the extension: bl_ext.<repo>.<id>.command_line
    from ..transfer_option_table import (
        OPTIONS_BY_NAME,
        TRANSFER_OPTIONS,
        tolerance_text,
    )
else:  # the top-level package command_line, its folder on sys.path (batch.py, a submitter)
    from transfer_option_table import (  # noqa: F401
        OPTIONS_BY_NAME,
        TRANSFER_OPTIONS,
        tolerance_text,
    )

JOB_FORMAT = "stretch-transfer-job"
JOB_VERSION = 1
SUMMARY_FORMAT = "stretch-transfer-job-summary"

# What a task may hold: batch.py's long options (``_`` for ``-``) and what JSON type each takes.
# "path" is a string resolved against the job file's folder; "names" a string or a list of them.
# The transfer options' fields are the option table's rows.
_FIELD_OF_KIND = {
    "flag": "flag",
    "switch": "switch",
    "number": "number",
    "choice": "choice",
    "vertex group": "string",
}
TASK_FIELDS: dict[str, str] = {
    "scene": "path",
    "source": "string",
    "target": "names",
    "key": "names",
    "all_keys": "flag",
    "keys": "string",
    "deformed": "string",
    "key_name": "string",
    "frames": "frames",
    "as_shape_keys": "flag",
    "cache_dir": "path",
    **{option.name: _FIELD_OF_KIND[option.kind] for option in TRANSFER_OPTIONS},
    "landmarks": "landmarks",
    "output": "path",
    "report": "path",
}
REQUIRED_FIELDS = ("scene", "source", "target", "output")
# A report is JSON: any other name is taken for a file the user meant to keep.
REPORT_SUFFIX = ".json"
# A run's landmarks (targets of their own topology): per target, per landmark, the source's
# and the target's vertex indices. A job task holds the table itself; the command line's
# --landmarks names a JSON file holding it.
LANDMARKS_HELP = '{"TARGET": {"NAME": {"source": [INDICES], "target": [INDICES]}}}'
# batch.py spells the key name option --name (the task's own "name" is its name in the job).
OPTION_OF_FIELD = {"key_name": "name"}


class JobError(Exception):
    """A job file that cannot be read or is not well formed; the message names the problem.

    ``missing`` is True when the file (or a report the summary needs) is not there at all.
    """

    def __init__(self, message: str, missing: bool = False) -> None:
        super().__init__(message)
        self.missing = missing


@dataclass(frozen=True)
class JobTask:
    """One task of a job: a batch run, by name, with the names of the tasks it waits for."""

    index: int
    name: str
    after: tuple[str, ...]
    fields: dict[str, Any]
    folder: Path  # the job file's folder, which relative paths start from

    def path(self, field_name: str) -> Path | None:
        value = self.fields.get(field_name)
        if value is None:
            return None
        path = Path(os.path.expanduser(value))
        return path if path.is_absolute() else self.folder / path

    @property
    def output(self) -> Path:
        return self.path("output")

    @property
    def report(self) -> Path:
        """Where the task's report goes: its own ``report``, or the output with ``.json``."""
        return self.path("report") or self.output.with_suffix(".json")

    @property
    def scene(self) -> Path:
        return self.path("scene")

    def digest(self) -> str:
        """What the task asks for, as a digest: a report from other fields is not this task's."""
        text = json.dumps({"fields": self.fields, "after": self.after}, sort_keys=True)
        return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


@dataclass(frozen=True)
class Job:
    """A job file, read and checked."""

    path: Path
    tasks: tuple[JobTask, ...]
    by_name: dict[str, JobTask] = field(default_factory=dict)

    def task(self, selector: str) -> JobTask:
        """A task by its name, or by its 0-based index in the file."""
        if selector in self.by_name:
            return self.by_name[selector]
        if re.fullmatch("-?[0-9]+", selector):
            index = int(selector)
            if 0 <= index < len(self.tasks):
                return self.tasks[index]
            raise JobError(
                f"{self.path.name}: no task {index} (the job has tasks 0 to {len(self.tasks) - 1})"
            )
        raise JobError(
            f"{self.path.name}: no task named '{selector}' "
            f"(the job's tasks: {', '.join(t.name for t in self.tasks)})"
        )

    def in_order(self) -> list[JobTask]:
        """Every task after the tasks it waits for; otherwise in the file's order."""
        done: set[str] = set()
        order: list[JobTask] = []
        waiting = list(self.tasks)
        while waiting:
            ready = [t for t in waiting if all(name in done for name in t.after)]
            task = ready[0]  # load_job refused cycles, so there is always one
            order.append(task)
            done.add(task.name)
            waiting.remove(task)
        return order


def load_job(path: str | os.PathLike) -> Job:
    """Read and check a job file; raises :class:`JobError` naming what is wrong."""
    path = Path(path).resolve()
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise JobError(f"no job file '{path}'", missing=True) from None
    except (OSError, UnicodeDecodeError) as error:
        raise JobError(f"cannot read the job file '{path}': {error}", missing=True) from None
    try:
        data = json.loads(text, object_pairs_hook=fields_once(path))
    except json.JSONDecodeError as error:
        raise JobError(f"{path.name}: not JSON: {error}") from None
    return parse_job(data, path)


def fields_once(path: Path):
    """A JSON object hook that refuses a field given twice (JSON keeps the last silently)."""

    def fields(pairs: list[tuple[str, Any]]) -> dict:
        seen: dict[str, Any] = {}
        for key, value in pairs:
            if key in seen:
                raise JobError(f'{path.name}: the field "{key}" is given twice in one object')
            seen[key] = value
        return seen

    return fields


def parse_job(data: Any, path: Path) -> Job:
    """Check a job file's contents (``data``, parsed JSON) read from ``path``."""
    where = path.name
    if not isinstance(data, dict):
        raise JobError(f"{where}: expected a JSON object, got {type(data).__name__}")
    if data.get("format") != JOB_FORMAT:
        raise JobError(f'{where}: expected "format": "{JOB_FORMAT}", got {data.get("format")!r}')
    version = data.get("version")
    if version != JOB_VERSION:
        raise JobError(
            f"{where}: this Stretch Transfer reads job files of version {JOB_VERSION}, "
            f"got version {version!r}"
        )
    unknown = sorted(set(data) - {"format", "version", "tasks"})
    if unknown:
        raise JobError(f"{where}: unknown field {', '.join(map(repr, unknown))}")
    raw_tasks = data.get("tasks")
    if not isinstance(raw_tasks, list) or not raw_tasks:
        raise JobError(f'{where}: expected "tasks": a non-empty list of task objects')
    tasks = [_parse_task(raw, index, path) for index, raw in enumerate(raw_tasks)]
    by_name: dict[str, JobTask] = {}
    for task in tasks:
        if task.name in by_name:
            raise JobError(f"{where}: two tasks are named '{task.name}'")
        by_name[task.name] = task
    for task in tasks:
        for name in task.after:
            if name not in by_name:
                raise JobError(
                    f"{where}: task '{task.name}' comes after '{name}', which no task is"
                )
            if name == task.name:
                raise JobError(f"{where}: task '{task.name}' comes after itself")
    _refuse_cycles(tasks, by_name, where)
    _refuse_report_over_inputs(tasks, path)
    _refuse_reads_without_after(tasks, by_name, where)
    _refuse_shared_caches(tasks, where)
    outputs: dict[Path, str] = {}
    for task in tasks:
        for written in (task.output, task.report):
            other = outputs.setdefault(written.resolve(), task.name)
            if other != task.name:
                raise JobError(f"{where}: tasks '{other}' and '{task.name}' both write '{written}'")
    return Job(path, tuple(tasks), by_name)


def _file_keys(path: Path) -> list:
    """What makes two paths one file: one path (normalised), or one file on disk (a link)."""
    keys: list = [os.path.normcase(os.path.abspath(path))]
    try:
        status = os.stat(path)
        keys.append((status.st_dev, status.st_ino))
    except OSError:  # not there yet: only its path names it
        pass
    return keys


def _file_index(named: dict[str, Path]) -> dict:
    """Each file of ``named`` (what it is, to its path) by its keys, the first named kept: one
    lookup per path to ask which of them a path is, however many there are."""
    index: dict = {}
    for what, path in named.items():
        for key in _file_keys(path):
            index.setdefault(key, what)
    return index


def _which(path: Path, index: dict) -> str | None:
    """Which file of a :func:`_file_index` ``path`` is (what it was named), or None."""
    return next((index[key] for key in _file_keys(path) if key in index), None)


def report_problem(report: Path, reads: dict[str, Path]) -> str | None:
    """Why a report may not be written at ``report`` (None if it may): it must end in ``.json``
    and be none of the files the run or job reads (``reads``: what each is, to its path)."""
    return _report_problem(report, _file_index(reads))


def _report_problem(report: Path, reads: dict) -> str | None:
    what = _which(report, reads)
    if what is not None:
        return f"the report '{report}' is the {what}: give the report a file of its own"
    if report.suffix.lower() != REPORT_SUFFIX:
        return f"the report '{report}' is not a {REPORT_SUFFIX} file"
    return None


def _refuse_report_over_inputs(tasks: list[JobTask], path: Path) -> None:
    """No task's report may be the job file, any task's scene, or not JSON."""
    named = {"job file": path}
    named.update({f"scene of task '{task.name}'": task.scene for task in tasks})
    reads = _file_index(named)
    for task in tasks:
        problem = _report_problem(task.report, reads)
        if problem is not None:
            default = (
                ""
                if "report" in task.fields
                else ' (the output with .json: name one with "report")'
            )
            raise JobError(f"{path.name}: task '{task.name}': {problem}{default}")


def _refuse_reads_without_after(
    tasks: list[JobTask], by_name: dict[str, JobTask], where: str
) -> None:
    """A task whose scene is another task's output must come after it (directly or not): on
    several processes it would otherwise read that file before it is written, or half way."""

    def before(task: JobTask) -> set[str]:
        seen: set[str] = set()
        waiting = list(task.after)
        while waiting:
            name = waiting.pop()
            if name not in seen:
                seen.add(name)
                waiting += by_name[name].after
        return seen

    writers = _file_index({task.name: task.output for task in tasks})
    for task in tasks:
        writer = _which(task.scene, writers)
        if writer is not None and writer != task.name and writer not in before(task):
            raise JobError(
                f"{where}: task '{task.name}' reads '{task.fields['scene']}', the output "
                f'of task \'{writer}\': add "after": ["{writer}"]'
            )


def _refuse_shared_caches(tasks: list[JobTask], where: str) -> None:
    """Point caches are named after the output (``<stem>.<target>.pc2``) in the cache folder:
    two tasks with one stem and one folder would each play whichever was written last."""
    writers: dict[tuple[str, str], str] = {}
    for task in tasks:
        if not task.fields.get("frames") or task.fields.get("as_shape_keys"):
            continue
        folder = task.path("cache_dir") or task.output.parent
        key = (os.path.normcase(os.path.abspath(folder)), task.output.stem.casefold())
        other = writers.setdefault(key, task.name)
        if other != task.name:
            raise JobError(
                f"{where}: tasks '{other}' and '{task.name}' both write point caches named "
                f"'{task.output.stem}.*.pc2' into '{folder}': give one another \"cache_dir\" "
                "or output name"
            )


def _parse_task(raw: Any, index: int, path: Path) -> JobTask:
    where = f"{path.name}: task {index}"
    if not isinstance(raw, dict):
        raise JobError(f"{where}: expected an object, got {type(raw).__name__}")
    name = raw.get("name", f"task-{index}")
    if not isinstance(name, str) or not name.strip() or name.startswith("-") or name.isdigit():
        raise JobError(
            f'{where}: "name" must be a non-empty string, not a number, not starting with "-"'
        )
    where = f"{path.name}: task '{name}'"
    after = raw.get("after", [])
    if isinstance(after, str):
        after = [after]
    if not (isinstance(after, list) and all(isinstance(a, str) for a in after)):
        raise JobError(f'{where}: "after" must be a task name or a list of them')
    fields = {k: v for k, v in raw.items() if k not in ("name", "after")}
    unknown = sorted(set(fields) - set(TASK_FIELDS))
    if unknown:
        hint = ' (the key name option is "key_name")' if "name" in unknown else ""
        raise JobError(f"{where}: unknown field {', '.join(map(repr, unknown))}{hint}")
    for required in REQUIRED_FIELDS:
        if fields.get(required) in (None, "", []):
            raise JobError(f'{where}: "{required}" is required')
    for key, value in fields.items():
        option = OPTIONS_BY_NAME.get(key)
        problem = _type_problem(TASK_FIELDS[key], value, option.choice_names if option else ())
        if problem:
            raise JobError(f'{where}: "{key}" {problem}, got {json.dumps(value)}')
    if "landmarks" in fields:
        targets = fields["target"]
        problem = landmark_problem(
            fields["landmarks"], [targets] if isinstance(targets, str) else targets
        )
        if problem:
            raise JobError(f'{where}: "landmarks": {problem}')
    if fields.get("replace") is False:
        raise JobError(
            f'{where}: "replace": false is not possible in a job: a task replaces the keys it '
            "writes, so that running it again writes the same file"
        )
    return JobTask(index, name, tuple(after), fields, path.parent)


def _type_problem(kind: str, value: Any, choices: tuple[str, ...] = ()) -> str | None:
    if kind in ("flag", "switch"):
        return None if isinstance(value, bool) else "must be true or false"
    if kind == "number":
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return None if ok else "must be a number"
    if kind == "choice":
        return None if value in choices else f"must be one of {', '.join(choices)}"
    if kind in ("string", "path"):
        return None if isinstance(value, str) and value else "must be a non-empty string"
    if kind == "names":
        if isinstance(value, str) and value:
            return None
        ok = isinstance(value, list) and value and all(isinstance(v, str) and v for v in value)
        return None if ok else "must be a name or a non-empty list of names"
    if kind == "landmarks":
        return None if isinstance(value, dict) and value else f"must be {LANDMARKS_HELP}"
    if kind == "frames":
        try:
            frame_range(value)
        except ValueError as error:
            return f"must be {FRAMES_HELP} or [FIRST, LAST] ({error})"
        return None
    raise AssertionError(kind)


def landmark_problem(table: Any, targets: list[str]) -> str | None:
    """What is wrong with a landmark table (:data:`LANDMARKS_HELP`) for a run onto
    ``targets``, in a phrase, or None. A landmark's name means one feature of the source, so
    it names the same source vertices for every target. The indices' range is checked once
    the meshes are read."""
    if not isinstance(table, dict) or not table:
        return f"expected {LANDMARKS_HELP}"
    sources: dict[str, list] = {}
    for target, marks in table.items():
        if target not in targets:
            return f"'{target}' is not a target of this run ({', '.join(targets)})"
        if not isinstance(marks, dict) or not marks:
            return f"'{target}': expected landmarks by name, got {json.dumps(marks)}"
        for name, mark in marks.items():
            where = f"'{target}', landmark '{name}'"
            if not name.strip():
                return f"'{target}': a landmark needs a name"
            if not isinstance(mark, dict) or set(mark) != {"source", "target"}:
                return f'{where}: expected {{"source": [INDICES], "target": [INDICES]}}'
            for side in ("source", "target"):
                ids = mark[side]
                whole = (
                    isinstance(ids, list)
                    and ids
                    and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in ids)
                )
                if not whole:
                    return f"{where}: {side} must be a non-empty list of vertex indices (0 or more)"
            first = sources.setdefault(name, sorted(set(mark["source"])))
            if first != sorted(set(mark["source"])):
                return f"landmark '{name}' names other source vertices for '{target}'"
    return None


FRAMES_HELP = 'FIRST-LAST like "1-48" (frames may be negative: "-5--1"), or one frame'


def frame_range(value: Any) -> tuple[int, int]:
    """``(first, last)`` from ``"FIRST-LAST"``, one frame (a number or its text) or, in a job
    file, ``[FIRST, LAST]``; raises ``ValueError`` naming what is wrong. The command line's
    ``--frames`` and a task's ``"frames"`` both read frames with it."""
    if isinstance(value, int) and not isinstance(value, bool):
        first = last = value
    elif (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        first, last = value
    elif isinstance(value, str) and (
        match := re.fullmatch(r"\s*(-?[0-9]+)\s*(?:-\s*(-?[0-9]+)\s*)?", value)
    ):
        first = int(match.group(1))
        last = first if match.group(2) is None else int(match.group(2))
    else:
        raise ValueError(f"expected {FRAMES_HELP}, got {json.dumps(value)}")
    if last < first:
        raise ValueError(f"the last frame {last} comes before the first {first}")
    return first, last


def _refuse_cycles(tasks: list[JobTask], by_name: dict[str, JobTask], where: str) -> None:
    state: dict[str, int] = {}  # 1 visiting, 2 done

    def visit(task: JobTask, trail: list[str]) -> None:
        if state.get(task.name) == 2:
            return
        if state.get(task.name) == 1:
            loop = trail[trail.index(task.name) :] + [task.name]
            raise JobError(f"{where}: tasks wait for each other in a circle: {' -> '.join(loop)}")
        state[task.name] = 1
        for name in task.after:
            visit(by_name[name], [*trail, task.name])
        state[task.name] = 2

    for task in tasks:
        visit(task, [])


# -- finished tasks and the summary ---------------------------------------------------------------


def file_digest(path: Path) -> str | None:
    """A digest of a file's contents (None if it cannot be read): the same on every machine
    that sees the file, where sizes and times of copies need not be."""
    digest = hashlib.blake2b(digest_size=16)
    try:
        with path.open("rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def file_record(path: Path) -> dict | None:
    """A file's size and digest (None if it is not there or cannot be read)."""
    try:
        size = path.stat().st_size
    except OSError:
        return None
    digest = file_digest(path)
    return None if digest is None else {"size": size, "digest": digest}


def task_record(task: JobTask, read: str | None, written: list[Path]) -> dict:
    """What a task's report says about the task, for ``--skip-done`` to compare against later:
    its settings, the digest of its scene as it was read (``read``, taken before opening it),
    and the size and digest of every file it wrote. Paths are named from the job file's
    folder, so that the record reads the same wherever the shared storage is mounted."""
    return {
        "job_task": task.name,
        "digest": task.digest(),
        "inputs": {task.fields["scene"]: read},
        "outputs": {_from_job_folder(task, path): file_record(path) for path in written},
    }


def _from_job_folder(task: JobTask, path: Path) -> str:
    try:
        return Path(os.path.relpath(path, task.folder)).as_posix()
    except ValueError:  # another drive (Windows)
        return str(path)


def read_report(task: JobTask) -> dict | None:
    """The task's report, or None if it is not there or not readable."""
    try:
        return json.loads(task.report.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def why_not_done(task: JobTask, report: dict | None = None) -> str | None:
    """Why this task is not done and up to date (None when it is): it did not finish, or with
    other fields, or its scene changed since it was read, or a file it wrote is gone or
    changed. ``report``: the task's report, when already read."""
    report = read_report(task) if report is None else report
    if not report:
        return "no report"
    if report.get("status") != "ok":
        return f"it did not finish ({report.get('status')})"
    record = report.get("task") or {}
    if record.get("digest") != task.digest():
        return "its report is for other fields"
    if record.get("inputs") != {task.fields["scene"]: file_digest(task.scene)}:
        return f"its scene '{task.fields['scene']}' changed since it was read"
    outputs = record.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        return "its report lists no outputs"
    for name, kept in outputs.items():
        if file_record(task.folder / name) != kept:
            return f"'{name}' is not the file it wrote"
    return None


def is_done(task: JobTask) -> bool:
    """Is this task done and up to date (what ``--skip-done`` skips)? See :func:`why_not_done`."""
    return why_not_done(task) is None


def summary(job: Job) -> dict:
    """The tasks' reports merged into one: each task's status, and the failures listed."""
    tasks = []
    for task in job.tasks:
        report = read_report(task)
        entry = {"name": task.name, "report": str(task.report)}
        if report is None:
            entry.update(status="not run", exit_code=None, error="no report")
        else:
            stale = why_not_done(task, report) if report.get("status") == "ok" else None
            entry.update(
                status="out of date" if stale else report.get("status"),
                exit_code=report.get("exit_code"),
                error=stale or report.get("error"),
                output=report.get("output"),
                keys=report.get("keys"),
                seconds=report.get("seconds"),
                up_to_date=stale is None and report.get("status") == "ok",
            )
        tasks.append(entry)
    failures = [t["name"] for t in tasks if t["status"] != "ok"]
    return {
        "format": SUMMARY_FORMAT,
        "version": JOB_VERSION,
        "job": str(job.path),
        "tasks": tasks,
        "ok": len(tasks) - len(failures),
        "failed": len(failures),
        "failures": failures,
    }
