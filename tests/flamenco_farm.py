# SPDX-License-Identifier: GPL-3.0-or-later
"""A real Flamenco farm on loopback for the tests: one Manager, one Worker, in a test folder.

The programs come from scripts/build_flamenco.py (built once into a cache outside the checkout).
Each farm gets a folder of its own:

    ROOT/manager/flamenco-manager      a hard link to the cached program (a copy across file
                                        systems): the Manager reads job types from the
                                        scripts/ folder beside its executable, so every farm
                                        has its own, and runs cannot see each other's
    ROOT/manager/scripts/stretch_transfer.js
    ROOT/manager/flamenco-manager.yaml  loopback port, no discovery, no Shaman, the variables
    ROOT/shared/                        the shared storage
    ROOT/worker/flamenco-worker.yaml    and FLAMENCO_HOME=ROOT/worker/home (its credentials)
    ROOT/*.log                          each program's output

Every process is started in a session of its own and stopped through its id: SIGTERM to its
process group (which also reaches a Blender the Worker is running), a wait, then SIGKILL.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from flamenco import submit_job  # the repository's root is on sys.path (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]
JOB_TYPE_SCRIPT = ROOT / "flamenco" / "stretch_transfer.js"
STANDIN = Path(__file__).resolve().parent / "blender_standin.py"
STOP_SECONDS = 15.0
START_SECONDS = 30.0


def free_loopback_port() -> int:
    """A TCP port nobody listens on now (the Manager takes it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def write_blender_standin(folder: Path) -> Path:
    """An executable ``blender`` that runs tests/blender_standin.py with this Python."""
    folder.mkdir(parents=True, exist_ok=True)
    executable = folder / "blender"
    quote = _shell_quote
    executable.write_text(f'#!/bin/sh\nexec {quote(sys.executable)} {quote(STANDIN)} "$@"\n')
    executable.chmod(0o755)
    return executable


def _shell_quote(path: str | Path) -> str:
    return "'" + str(path).replace("'", "'\\''") + "'"


@dataclass
class Process:
    name: str
    popen: subprocess.Popen
    log: Path


@dataclass
class FlamencoFarm:
    root: Path
    manager_program: Path
    worker_program: Path
    blender: Path  # what the Manager's `blender` variable names
    worker_environment: dict[str, str] = field(default_factory=dict)
    url: str = ""
    processes: list[Process] = field(default_factory=list)

    @property
    def shared(self) -> Path:
        return self.root / "shared"

    # -- starting ---------------------------------------------------------------------------

    def start_manager(self) -> None:
        folder = self.root / "manager"
        (folder / "scripts").mkdir(parents=True)
        self.shared.mkdir(parents=True, exist_ok=True)
        program = folder / self.manager_program.name
        try:
            os.link(self.manager_program, program)
        except OSError:  # another file system, or no hard links there
            shutil.copy2(self.manager_program, program)
        shutil.copy2(JOB_TYPE_SCRIPT, folder / "scripts" / JOB_TYPE_SCRIPT.name)
        port = free_loopback_port()
        self.url = f"http://127.0.0.1:{port}"
        (folder / "flamenco-manager.yaml").write_text(
            _manager_config(port, self.shared, self.blender), encoding="utf-8"
        )
        self._start("manager", [str(program)], folder, {"FLAMENCO_HOME": str(folder / "home")})
        self._wait_until_listening()

    def start_worker(self) -> None:
        """Start the Worker. Submit jobs first: an idle Worker asks for work every 20 s only."""
        folder = self.root / "worker"
        folder.mkdir(parents=True)
        (folder / "flamenco-worker.yaml").write_text(
            f"manager_url: {self.url}/\n"
            "task_types: [blender, file-management, misc]\n"
            "worker_name: stretch-transfer-test\n",
            encoding="utf-8",
        )
        environment = {"FLAMENCO_HOME": str(folder / "home"), **self.worker_environment}
        self._start("worker", [str(self.worker_program)], folder, environment)

    def _start(self, name: str, command: list[str], cwd: Path, environment: dict) -> None:
        log = self.root / f"{name}.log"
        with open(log, "wb") as output:
            popen = subprocess.Popen(
                command,
                cwd=cwd,
                env={**os.environ, **environment},
                stdin=subprocess.DEVNULL,
                stdout=output,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group, stopped as a whole
            )
        self.processes.append(Process(name, popen, log))

    def _wait_until_listening(self) -> None:
        manager = self.processes[-1]
        deadline = time.monotonic() + START_SECONDS
        while time.monotonic() < deadline:
            if manager.popen.poll() is not None:
                raise RuntimeError(f"the Manager exited ({manager.popen.returncode}):\n"
                                   + self.log_tail("manager"))  # fmt: skip
            try:
                submit_job.request_json(self.url, "GET", "/api/v3/version")
                return
            except submit_job.ManagerError:
                time.sleep(0.1)
        raise RuntimeError(f"the Manager did not answer in {START_SECONDS:g} s:\n"
                           + self.log_tail("manager"))  # fmt: skip

    # -- stopping ---------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop every process this farm started, the Worker before the Manager it signs off at."""
        while self.processes:
            process = self.processes.pop()
            _stop_process_group(process.popen)

    # -- looking ----------------------------------------------------------------------------

    def api(self, method: str, path: str, body=None):
        return submit_job.request_json(self.url, method, path, body)

    def tasks(self, job_id: str) -> list[dict]:
        """The job's tasks in the order the job type made them."""
        tasks = self.api("GET", f"/api/v3/jobs/{job_id}/tasks")["tasks"]
        return sorted(tasks, key=lambda task: task["index_in_job"])

    def describe_job(self, job_id: str) -> str:
        """Each task's status and whole log, and the programs' last lines: for failures."""
        lines = []
        try:
            for task in self.tasks(job_id):
                lines.append(f"--- task {task['name']}: {task['status']}")
                lines.append(submit_job.task_log(self.url, task["id"]))
        except submit_job.SubmitError as error:
            lines.append(f"(the Manager did not answer: {error})")
        for process in ("manager", "worker"):
            lines.append(f"--- last lines of the {process}'s log")
            lines.append(self.log_tail(process))
        return "\n".join(lines)

    def log_tail(self, name: str, lines: int = 40) -> str:
        log = self.root / f"{name}.log"
        if not log.exists():
            return "(no log)"
        return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])


def _manager_config(port: int, shared: Path, blender: Path) -> str:
    # JSON strings are YAML strings: no quoting rules of YAML's own to get wrong for paths.
    return f"""\
_meta:
  version: 3
manager_name: stretch-transfer-test
database: flamenco-manager.sqlite
listen: 127.0.0.1:{port}
autodiscoverable: false
local_manager_storage_path: ./flamenco-manager-storage
shared_storage_path: {json.dumps(str(shared))}
shaman:
  enabled: false
variables:
  blender:
    values:
      - platform: all
        value: {json.dumps(str(blender))}
  blenderArgs:
    values:
      - platform: all
        value: -b
"""


def _stop_process_group(popen: subprocess.Popen) -> None:
    """SIGTERM to the process group the process leads, a wait, then SIGKILL; then reap it."""
    if popen.returncode is None:
        _signal_group(popen.pid, signal.SIGTERM)
        if not _exited_unreaped(popen.pid, STOP_SECONDS):
            _signal_group(popen.pid, signal.SIGKILL)
            _exited_unreaped(popen.pid, STOP_SECONDS)
        # Not reaped yet, the leader's id cannot belong to any other process: so this reaches
        # only what it left in its group (a Blender the Worker was running), and nothing else.
        _signal_group(popen.pid, signal.SIGKILL)
    popen.wait(timeout=STOP_SECONDS)


def _signal_group(group: int, sig: int) -> None:
    try:
        os.killpg(group, sig)
    except (ProcessLookupError, PermissionError):  # nothing left in the group
        pass


def _exited_unreaped(pid: int, seconds: float) -> bool:
    """Wait up to ``seconds`` for the child to exit, leaving it a zombie (WNOWAIT)."""
    deadline = time.monotonic() + seconds
    while True:
        if os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
