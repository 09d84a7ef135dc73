# SPDX-License-Identifier: GPL-3.0-or-later
"""A job file's tasks run: one by one in this process, or several at once in processes of their
own, ``after`` waited for; and the tasks' reports merged (``--summary``)."""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from . import job_files
from .arguments import task_request
from .exit_codes import (
    EXIT_INTERRUPTED,
    EXIT_MISSING,
    EXIT_OK,
    EXIT_USAGE,
    EXIT_WRITE,
    PROGRAM,
    BatchError,
)
from .interruptions import Interrupted
from .single_run import run_once

if TYPE_CHECKING:  # the program hands the extension's api down (see __init__)
    from .. import api  # noqa: F401


def read_job(args: argparse.Namespace) -> job_files.Job:
    """The job file of ``--job``, read and checked, and the task ``--task`` names found in it
    (before Blender is started): a :class:`BatchError` naming what is wrong otherwise."""
    try:
        job = job_files.load_job(args.job)
        if args.task not in (None, "all"):
            job.task(args.task)
    except job_files.JobError as error:
        raise BatchError(EXIT_MISSING if error.missing else EXIT_USAGE, str(error)) from None
    return job


def run_job(bpy, api, args: argparse.Namespace, job: job_files.Job) -> int:
    """``--job FILE --task N|all`` or ``--summary``, on the job :func:`read_job` read."""
    if args.summary:
        return job_summary(api, job, args)
    if args.task_server:
        return serve_tasks(bpy, api, args, job)
    tasks = job.in_order() if args.task == "all" else [job.task(args.task)]
    processes = task_processes(api, args.workers, len(tasks)) if args.task == "all" else 1
    if processes > 1:
        threads = max(1, usable_cores(args.workers) // processes)
        return run_tasks_in_processes(bpy, job, tasks, args, processes, threads)
    codes: dict[str, int] = {}
    for task in tasks:
        reason = why_not_run(task, codes, args.skip_done)
        if reason is not None:
            codes[task.name] = reason
            continue
        if not args.quiet:
            print(f"Task '{task.name}'", flush=True)
        try:
            task_args = task_request(task, args.quiet, args.workers)
        except BatchError as error:
            print(f"{PROGRAM}: error: task '{task.name}': {error}", file=sys.stderr, flush=True)
            codes[task.name] = error.code
            continue
        codes[task.name] = run_once(bpy, api, task_args, inside_blender=False, task=task)
        if codes[task.name] >= EXIT_INTERRUPTED:
            return codes[task.name]  # a signal stops the whole job, not just this task
    return next((code for code in codes.values() if code != EXIT_OK), EXIT_OK)


def why_not_run(task, codes: dict[str, int], skip_done: bool) -> int | None:
    """The exit code that stands for ``task`` without running it (a task it comes after
    failed; or it is done and up to date, with ``--skip-done``), else None: run it."""
    failed = [name for name in task.after if codes.get(name, EXIT_OK) != EXIT_OK]
    if failed:
        print(
            f"{PROGRAM}: error: task '{task.name}' not run: it comes after '{failed[0]}', "
            "which failed",
            file=sys.stderr,
            flush=True,
        )
        return codes[failed[0]]
    if skip_done and job_files.is_done(task):
        print(f"Task '{task.name}' is done and up to date: skipped", flush=True)
        return EXIT_OK
    return None


# What a task process runs: the command line's entry point, beside this package.
ENTRY_POINT = Path(__file__).resolve().parent.parent / "batch.py"

# A Blender process, the bpy module and a pair's setup take about this much memory before any
# solve; a worker process is started only where the memory available holds it.
PROCESS_BYTES = 2_000_000_000


def usable_cores(workers: int | None) -> int:
    """``--workers`` (every core when not given), never more than the cores."""
    cores = os.cpu_count() or 1
    return min(workers or cores, cores)


def task_processes(api, workers: int | None, tasks: int) -> int:
    """How many tasks run at once, each in its own process: ``workers`` or every core, never
    more than the cores, as far as the memory holds a process each (a process runs one .blend
    at a time)."""
    if tasks < 2 or workers == 1:
        return 1
    cores = usable_cores(workers)
    available = api.available_memory()
    if available is not None:
        cores = min(cores, max(1, available // PROCESS_BYTES))
    return max(1, min(cores, tasks))


def run_tasks_in_processes(bpy, job, tasks, args: argparse.Namespace, processes, threads) -> int:
    """``--task all`` on ``processes`` task processes: a task starts once every task it comes
    after has finished well, in a Blender (or bpy module) process with ``threads`` solve
    workers. A task process runs one task after another (:func:`serve_tasks`): Blender and the
    extension start once per process, not once per task. A signal stops them all: each leaves
    its outputs as it found them."""
    codes: dict[str, int] = {}
    waiting = list(tasks)  # in an order their "after" lists allow
    servers: list[TaskServer] = []
    running: dict[str, TaskServer] = {}
    try:
        while waiting or running:
            for task in list(waiting):
                idle = [s for s in servers if s.task is None and s.alive]
                if not idle and len(servers) >= processes:
                    break
                if any(name in running or name in (t.name for t in waiting) for name in task.after):
                    continue  # what it needs is not finished yet
                waiting.remove(task)
                reason = why_not_run(task, codes, args.skip_done)
                if reason is not None:
                    codes[task.name] = reason
                    continue
                if not idle:
                    servers.append(TaskServer(task_command(bpy, job, args, threads)))
                    idle = servers[-1:]
                if not args.quiet:
                    print(f"Task '{task.name}' (in task process {servers.index(idle[0]) + 1})")
                    sys.stdout.flush()
                idle[0].give(task.name)
                running[task.name] = idle[0]
            time.sleep(0.05)
            for name, server in list(running.items()):
                code = server.finished()
                if code is not None:
                    codes[name] = code
                    del running[name]
            for server in [s for s in servers if s.task is None and not s.alive]:
                server.close()
                servers.remove(server)
    except Interrupted:
        for server in servers:
            server.stop(signal.SIGTERM)
        for name, server in running.items():
            codes[name] = server.wait_for_task()
        raise
    finally:
        for server in servers:
            server.close()
    return next((codes[t.name] for t in tasks if codes.get(t.name, EXIT_OK) != EXIT_OK), EXIT_OK)


# The line a task process writes on its standard output after each task, with the task's name
# and exit code (JSON); every other line is the task's own and is passed on.
TASK_DONE = "\x1estretch-transfer task done "


def serve_tasks(bpy, api, args: argparse.Namespace, job: job_files.Job) -> int:
    """``--task-server``: run the tasks named on standard input (one JSON string a line), one
    after another, each answered by a :data:`TASK_DONE` line; leave at the end of the input,
    or after a task a signal stopped (with its code)."""
    for line in sys.stdin:
        name = json.loads(line)
        try:
            task = job.task(name)
            task_args = task_request(task, args.quiet, args.workers)
        except (job_files.JobError, BatchError) as error:
            print(f"{PROGRAM}: error: task '{name}': {error}", file=sys.stderr, flush=True)
            code = getattr(error, "code", EXIT_USAGE)
        else:
            code = run_once(bpy, api, task_args, inside_blender=False, task=task)
        sys.stdout.write(TASK_DONE + json.dumps({"task": name, "exit": code}) + "\n")
        sys.stdout.flush()
        if code >= EXIT_INTERRUPTED:
            return code
    return EXIT_OK


class TaskServer:
    """A task process (:func:`serve_tasks`) and the task it runs now (None when idle).

    Its standard output is read on a thread: the tasks' lines are passed on to this process's
    own, the :data:`TASK_DONE` lines say a task finished.
    """

    def __init__(self, command: list[str]) -> None:
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        self.task: str | None = None
        self._done: queue.Queue[int] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def give(self, name: str) -> None:
        self.task = name
        try:
            self.process.stdin.write(json.dumps(name) + "\n")
            self.process.stdin.flush()
        except OSError:
            pass  # it has ended: finished() says how

    def finished(self) -> int | None:
        """The exit code of the task it runs once that has finished, else None; a process
        that ended during a task (a crash, a SIGKILL) has that task end with it."""
        try:
            code = self._done.get_nowait()
        except queue.Empty:
            if self.alive or self._reader.is_alive():
                return None
            code = process_exit_code(self.task, self.process.returncode)
        self.task = None
        return code

    def wait_for_task(self) -> int:
        """The running task's exit code, waiting for it (after :meth:`stop`)."""
        self._reader.join()
        code = self.finished()
        return code if code is not None else process_exit_code(self.task, self.process.wait())

    def stop(self, number: int) -> None:
        if self.alive:
            self.process.send_signal(number)

    def close(self) -> None:
        """Let it leave at the end of its input, and wait."""
        try:
            self.process.stdin.close()
        except OSError:
            pass
        self.process.wait()
        self._reader.join()

    def _read(self) -> None:
        for line in self.process.stdout:
            if line.startswith(TASK_DONE):
                self._done.put(int(json.loads(line[len(TASK_DONE) :])["exit"]))
            else:
                sys.stdout.write(line)
                sys.stdout.flush()


def process_exit_code(name: str, returncode: int) -> int:
    """A task process's exit code as this run's: a process a signal ended (a crash, or a
    SIGKILL) has no report and printed nothing, so say so, and count it as shells do."""
    if returncode >= 0:
        return returncode
    number = -returncode
    try:
        what = signal.Signals(number).name
    except ValueError:
        what = f"signal {number}"
    print(
        f"{PROGRAM}: error: task '{name}': its process was ended by {what} (exit "
        f"{EXIT_INTERRUPTED + number}); its outputs are as they were before it",
        file=sys.stderr,
        flush=True,
    )
    return EXIT_INTERRUPTED + number


def task_command(bpy, job, args: argparse.Namespace, threads: int) -> list[str]:
    """The command line of a new task process for ``job`` (:func:`serve_tasks`), as this
    process runs."""
    own = ["--job", str(job.path), "--task-server", f"--workers={threads}"]
    own += ["--quiet"] if args.quiet else []
    blender = getattr(bpy.app, "binary_path", "")
    if blender:  # Blender itself: a background Blender with this script
        return [blender, "--background", "--python", str(ENTRY_POINT), "--", *own]
    return [sys.executable, str(ENTRY_POINT), *own]


def job_summary(api, job, args: argparse.Namespace) -> int:
    """Every task's report merged: printed, and written to ``--report`` when given."""
    merged = job_files.summary(job)
    if args.report is not None:
        reads = {"job file": job.path}
        for task in job.tasks:
            reads[f"scene of task '{task.name}'"] = task.scene
            reads[f"output of task '{task.name}'"] = task.output
            reads[f"report of task '{task.name}'"] = task.report
        problem = job_files.report_problem(args.report.resolve(), reads)
        if problem is not None:
            print(f"{PROGRAM}: error: {problem}", file=sys.stderr, flush=True)
            return EXIT_USAGE
        try:
            api.check_output_paths({"report": args.report.resolve()})
            api.write_report(args.report.resolve(), merged)
        except (api.CannotWriteError, OSError) as error:
            print(f"{PROGRAM}: error: cannot write the summary: {error}", file=sys.stderr)
            return EXIT_WRITE
    if not args.quiet:
        for entry in merged["tasks"]:
            error = f": {entry['error']}" if entry.get("error") else ""
            print(f"{entry['name']}: {entry['status']}{error}", flush=True)
        print(f"{merged['ok']} ok, {merged['failed']} failed", flush=True)
    codes = [t["exit_code"] for t in merged["tasks"] if t["status"] != "ok"]
    if not codes:
        return EXIT_OK
    return next((code for code in codes if code), EXIT_MISSING)
