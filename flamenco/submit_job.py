# SPDX-License-Identifier: GPL-3.0-or-later
"""Submit a Stretch Transfer job file to a Flamenco Manager, as one job of type stretch-transfer.

From a shell (any Python 3.11+, nothing to install; the job file on shared storage):

    python submit_job.py /shared/shots/heads.json --manager http://farm:8080 --wait

From Blender's Python console (the extension installed from the default repository):

    from bl_ext.user_default.stretch_transfer.flamenco import submit_job
    job_id = submit_job.submit("//heads.json", manager="http://farm:8080")

The job file is read and checked here, by the same ``command_line/job_files.py`` that
``batch.py`` reads it with (so the farm is sent only jobs whose tasks would run), because the
Manager's job compiler cannot read files; the task names, their ``after`` lists and their
output folders travel in the job's hidden ``tasks`` setting. See docs/farm.md for the job
type's settings and what the Workers run.

Exit codes: 0 submitted (with --wait: the job completed), 2 bad arguments or job file, 3 the
Manager cannot be reached or refused the job, 4 (with --wait) the job failed or was canceled,
5 (with --wait) the job did not finish within --timeout.
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

if __package__ and "." in __package__:  # inside the extension: bl_ext.<repo>.<id>.flamenco
    from ..command_line import job_files
else:  # a script, or a checkout on sys.path: the folder above this one holds command_line/
    _EXTENSION_FOLDER = str(Path(__file__).resolve().parent.parent)
    if _EXTENSION_FOLDER not in sys.path:
        sys.path.insert(0, _EXTENSION_FOLDER)
    from command_line import job_files

JOB_TYPE = "stretch-transfer"
FINAL_JOB_STATUSES = frozenset({"completed", "failed", "canceled"})
REQUEST_TIMEOUT_SECONDS = 30.0


class SubmitError(Exception):
    """A problem that stops the submission; ``exit_code`` is the command line's exit code."""

    exit_code = 2


class JobFileError(SubmitError):
    """The job file cannot be read or is not a valid Stretch Transfer job."""


class ManagerError(SubmitError):
    """The Manager cannot be reached, or answered with an error."""

    exit_code = 3


class JobFailed(SubmitError):
    """With waiting: the job ended failed or canceled."""

    exit_code = 4


class JobTimeout(SubmitError):
    """With waiting: the job was not finished in time."""

    exit_code = 5


@dataclass(frozen=True)
class TaskEntry:
    """What the job type needs of one task of the job file."""

    index: int
    name: str
    after: tuple[str, ...]
    folders: tuple[str, ...]  # output folders, relative to the job file's folder or absolute

    def as_setting(self) -> dict[str, Any]:
        return {"name": self.name, "after": list(self.after), "folders": list(self.folders)}


# -- the job file ---------------------------------------------------------------------------------


def read_task_entries(job_file: Path) -> list[TaskEntry]:
    """The job file's tasks, checked by ``command_line/job_files.py`` exactly as ``batch.py``
    checks them (every field, names, ``after`` lists, cycles, outputs), so that the farm is
    never sent a job that its tasks would refuse."""
    try:
        job = job_files.load_job(job_file)
    except job_files.JobError as error:
        raise JobFileError(str(error)) from None
    return [
        TaskEntry(task.index, task.name, task.after, output_folders(task.fields, task.name))
        for task in job.tasks
    ]


def output_folders(task: dict[str, Any], name: str) -> tuple[str, ...]:
    """The folders a task writes into (its output's, its report's, its caches'), as written.

    The job type creates them on the Worker before Blender starts, so a new folder on shared
    storage needs no one to make it first. ``report`` defaults to the output's own folder.
    """
    folders: list[str] = []
    for key in ("output", "report", "cache_dir"):
        value = task.get(key)
        if value is None:
            continue
        if not isinstance(value, str) or not value:
            raise JobFileError(f'the "{key}" of task "{name}" must be a path')
        # The job file may come from Windows; its folder is what counts, in either notation.
        path = PurePosixPath(value.replace("\\", "/"))
        folder = str(path if key == "cache_dir" else path.parent)
        if folder not in (".", "") and folder not in folders:
            folders.append(folder)
    return tuple(folders)


# -- the Flamenco job -----------------------------------------------------------------------------


def submitter_platform() -> str:
    """This machine's platform as Flamenco names it (Go's GOOS), for its two-way variables."""
    return {"win32": "windows", "cygwin": "windows"}.get(sys.platform, sys.platform)


def absolute_path(path: str | os.PathLike) -> Path:
    """An absolute path; inside Blender ``//`` means the open .blend file's folder."""
    text = os.fspath(path)
    if text.startswith("//"):
        bpy = sys.modules.get("bpy")  # imported in Blender; not worth importing elsewhere
        if bpy is None or not bpy.data.filepath:
            message = f"{text}: a //-path is relative to the open blend file, and there is none"
            raise JobFileError(message)
        text = bpy.path.abspath(text)
    # Not resolve(): shared storage is often reached through a symbolic link, and the link's
    # path is the one the Manager's two-way variables know.
    return Path(os.path.abspath(Path(text).expanduser()))


def build_job(
    job_file: str | os.PathLike,
    *,
    name: str | None = None,
    priority: int = 50,
    workers: int = 0,
    skip_done: bool = False,
    summary_report: str | os.PathLike | None = "",
    batch_script: str = "",
    worker_tag: str | None = None,
) -> dict[str, Any]:
    """The JSON body of ``POST /api/v3/jobs`` for a job file (checked here, not sent yet).

    ``summary_report``: ``""`` (the default) for ``<job file stem>.summary.json`` beside the job
    file, ``None`` for no summary task, or a path. ``batch_script``: empty to run the
    extension's ``--command stretch_transfer``, or batch.py's path as the Workers see it.
    """
    if not isinstance(workers, int) or workers < 0:
        raise JobFileError(f"workers must be a whole number of at least 0, not {workers!r}")
    path = absolute_path(job_file)
    entries = read_task_entries(path)
    folder = path.parent
    if summary_report == "":
        summary_report = f"{path.stem}.summary.json"  # relative: beside the job file
    elif summary_report is not None:
        summary_report = str(absolute_path(summary_report))

    landing = [folder / f for f in (f for e in entries for f in e.folders)]
    if summary_report:
        landing.append((folder / summary_report).parent)
    try:
        output_folder = Path(os.path.commonpath(landing)) if landing else folder
    except ValueError:  # other drives, or another platform's absolute paths
        output_folder = folder

    job: dict[str, Any] = {
        "name": name or f"stretch transfer {path.stem}",
        "type": JOB_TYPE,
        "priority": priority,
        "submitter_platform": submitter_platform(),
        "settings": {
            "job_file": str(path),
            "tasks": json.dumps([entry.as_setting() for entry in entries]),
            "output_folder": str(output_folder),
            "workers": workers,
            "skip_done": skip_done,
            "summary_report": summary_report or "",
            "batch_script": batch_script,
        },
        "metadata": {},
    }
    try:
        job["metadata"]["user.name"] = getpass.getuser()
    except (OSError, KeyError, ImportError):  # no user name to be had: leave it out
        pass
    if worker_tag:
        job["worker_tag"] = worker_tag
    return job


def submit(
    job_file: str | os.PathLike,
    manager: str,
    *,
    wait: bool = False,
    timeout: float | None = None,
    echo=print,
    **job_options,
) -> str:
    """Submit a job file to the Manager at ``manager``; return the Flamenco job's id.

    ``job_options`` are :func:`build_job`'s. With ``wait``, return once the job completed
    (raise :class:`JobFailed` or :class:`JobTimeout` otherwise), printing its progress.
    """
    job = build_job(job_file, **job_options)
    job_type = request_json(manager, "GET", f"/api/v3/jobs/type/{JOB_TYPE}", not_found=(
        f"the Manager at {manager} has no job type {JOB_TYPE}: copy flamenco/stretch_transfer.js "
        "into the scripts/ folder next to its flamenco-manager executable"
    ))  # fmt: skip
    # The etag makes the Manager refuse the job if the job type changed since it was read.
    job["type_etag"] = job_type["etag"]
    created = request_json(manager, "POST", "/api/v3/jobs", job)
    job_id = created["id"]
    tasks = len(json.loads(job["settings"]["tasks"]))
    summary = " and a summary" if job["settings"]["summary_report"] else ""
    echo(
        f"submitted {job['name']!r} as Flamenco job {job_id} ({tasks} tasks{summary}); "
        f"outputs land in {job['settings']['output_folder']}"
    )
    if wait:
        wait_for_job(manager, job_id, timeout=timeout, echo=echo)
    return job_id


def wait_for_job(
    manager: str, job_id: str, *, timeout: float | None = None, poll: float = 0.5, echo=print
) -> dict[str, Any]:
    """Follow a job until it completed; return it. Raise JobFailed / JobTimeout otherwise."""
    deadline = None if timeout is None else time.monotonic() + timeout
    last = None
    while True:
        job = request_json(manager, "GET", f"/api/v3/jobs/{job_id}")
        progress = (job["status"], job.get("activity", ""))
        if progress != last:
            echo(f"job {job_id}: {job['status']} {job.get('activity', '')}".rstrip())
            last = progress
        if job["status"] == "completed":
            return job
        if job["status"] in FINAL_JOB_STATUSES:
            raise JobFailed(f"job {job_id} {job['status']}: {job.get('activity', '')}")
        if deadline is not None and time.monotonic() > deadline:
            raise JobTimeout(f"job {job_id} is still {job['status']} after {timeout:g} s")
        time.sleep(poll)


def task_log(manager: str, task_id: str) -> str:
    """A task's whole log as the Manager keeps it (worker output included)."""
    info = request_json(manager, "GET", f"/api/v3/tasks/{task_id}/log")
    if not info or not info.get("url"):
        return ""
    with _open(manager, "GET", info["url"]) as response:
        return response.read().decode("utf-8", "replace")


# -- HTTP -----------------------------------------------------------------------------------------


def manager_url(manager: str) -> str:
    """``farm:8080`` or ``http://farm:8080/`` as ``http://farm:8080``."""
    url = manager.strip().rstrip("/")
    return url if "://" in url else f"http://{url}"


def request_json(
    manager: str, method: str, path: str, body: Any = None, *, not_found: str | None = None
) -> Any:
    """One REST call to the Manager; its JSON answer (None for an empty one)."""
    try:
        with _open(manager, method, path, body) as response:
            payload = response.read()
    except urllib.error.HTTPError as error:
        if error.code == 404 and not_found:
            raise ManagerError(not_found) from None
        try:
            message = json.loads(error.read()).get("message", "")
        except (ValueError, AttributeError, OSError):
            message = error.reason
        refusal = f"the Manager refused {method} {path} ({error.code}): {message}"
        raise ManagerError(refusal) from None
    except (urllib.error.URLError, OSError) as error:
        reason = getattr(error, "reason", error)
        unreachable = f"cannot reach the Manager at {manager_url(manager)}: {reason}"
        raise ManagerError(unreachable) from None
    return json.loads(payload) if payload.strip() else None


def _open(manager: str, method: str, path: str, body: Any = None):
    data = None if body is None else json.dumps(body).encode("utf-8")
    request = urllib.request.Request(
        urllib.parse.urljoin(manager_url(manager) + "/", path.lstrip("/")),
        data=data,
        method=method,
        headers={"Content-Type": "application/json", "Accept": "application/json"},
    )
    return urllib.request.urlopen(request, timeout=REQUEST_TIMEOUT_SECONDS)


# -- command line ---------------------------------------------------------------------------------


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="submit_job.py",
        description="Submit a Stretch Transfer job file to a Flamenco Manager "
        "(job type stretch-transfer: one Flamenco task per task of the file).",
        epilog="Exit codes: 0 submitted (with --wait: completed), 2 bad arguments or job file, "
        "3 Manager unreachable or refused the job, 4 job failed or canceled, 5 timed out.",
    )
    parser.add_argument("job_file", help="the job file (JSON), on storage the Workers share")
    parser.add_argument(
        "--manager",
        default=os.environ.get("FLAMENCO_MANAGER"),
        help="the Manager's URL, like http://farm:8080 (default: $FLAMENCO_MANAGER)",
    )
    parser.add_argument("--name", help="the job's name in Flamenco (default: from the file)")
    parser.add_argument("--priority", type=int, default=50, help="Flamenco priority (default 50)")
    parser.add_argument(
        "--workers", type=int, default=0,
        help="solves at once per task (batch.py --workers K, never more than the Worker's "
        "cores; default: every core)",
    )  # fmt: skip
    parser.add_argument(
        "--skip-done", action="store_true",
        help="skip tasks whose output is up to date (batch.py --skip-done)",
    )  # fmt: skip
    summary = parser.add_mutually_exclusive_group()
    summary.add_argument(
        "--summary-report", metavar="FILE",
        help="the merged report (default: JOB-STEM.summary.json beside the job file)",
    )  # fmt: skip
    summary.add_argument("--no-summary", action="store_true", help="no summary task")
    parser.add_argument(
        "--batch-script", default="", metavar="PATH",
        help="run this batch.py (as the Workers see it) with --python instead of the "
        "extension's --command stretch_transfer",
    )  # fmt: skip
    parser.add_argument("--worker-tag", help="only Workers with this tag (its id) take the job")
    parser.add_argument("--wait", action="store_true", help="follow the job until it ends")
    parser.add_argument("--timeout", type=float, help="with --wait: give up after this many s")
    parser.add_argument(
        "--dry-run", action="store_true", help="print the job's JSON instead of submitting it"
    )
    arguments = parser.parse_args(argv)
    if not arguments.dry_run and not arguments.manager:
        parser.error("--manager is required (or set $FLAMENCO_MANAGER)")
    return arguments


def main(argv: list[str] | None = None) -> int:
    arguments = parse_arguments(sys.argv[1:] if argv is None else argv)
    options = {
        "name": arguments.name,
        "priority": arguments.priority,
        "workers": arguments.workers,
        "skip_done": arguments.skip_done,
        "summary_report": None if arguments.no_summary else (arguments.summary_report or ""),
        "batch_script": arguments.batch_script,
        "worker_tag": arguments.worker_tag,
    }
    try:
        if arguments.dry_run:
            print(json.dumps(build_job(arguments.job_file, **options), indent=1))
            return 0
        submit(
            arguments.job_file, arguments.manager, wait=arguments.wait,
            timeout=arguments.timeout, **options,
        )  # fmt: skip
    except SubmitError as error:
        print(f"submit_job: error: {error}", file=sys.stderr)
        return error.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
