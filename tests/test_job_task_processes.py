# SPDX-License-Identifier: GPL-3.0-or-later
"""A job's task processes as the job's run sees them, without Blender: a stand-in process that
speaks the task processes' protocol (a task name a line in, a "task done" line out)."""

from __future__ import annotations

import signal
import sys
import time

import pytest

from command_line.job_runs import TASK_DONE, TaskServer

# A task process that answers "done" with exit code 0 for task "good", says a line of its
# own first, and kills itself (as a crash or a SIGKILL would) when given task "crash".
STAND_IN = f"""
import json, os, signal, sys
for line in sys.stdin:
    name = json.loads(line)
    if name == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    print("working on", name, flush=True)
    print({TASK_DONE!r} + json.dumps({{"task": name, "exit": 0}}), flush=True)
"""


def finished(server: TaskServer, seconds: float = 20.0) -> int:
    deadline = time.monotonic() + seconds
    while (code := server.finished()) is None:
        assert time.monotonic() < deadline, "the task never finished"
        time.sleep(0.02)
    return code


def test_a_task_process_runs_one_task_after_another_and_passes_their_lines_on(capsys):
    server = TaskServer([sys.executable, "-c", STAND_IN])
    for name in ("good", "good again"):
        server.give(name)
        assert finished(server) == 0 and server.task is None
    assert server.alive  # the same process, waiting for the next task
    server.close()
    assert server.process.returncode == 0
    out = capsys.readouterr().out
    assert "working on good\n" in out and "working on good again\n" in out
    assert TASK_DONE not in out  # the protocol's own lines are not passed on


@pytest.mark.skipif(sys.platform == "win32", reason="no SIGKILL")
def test_a_task_process_killed_during_a_task_ends_that_task_with_the_signals_code(capsys):
    server = TaskServer([sys.executable, "-c", STAND_IN])
    server.give("crash")
    assert finished(server) == 128 + signal.SIGKILL
    assert not server.alive
    server.close()
    assert "task 'crash': its process was ended by SIGKILL" in capsys.readouterr().err
