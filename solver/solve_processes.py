# SPDX-License-Identifier: GPL-3.0-or-later
"""Solves in worker processes: a :class:`~solver.Transfer` set up and solved in another Python.

Threads in one process share its interpreter lock, and a solve spends much of its time in
Python between NumPy calls, so two threads gain far less than two cores. A
:class:`SolveProcess` is a plain Python interpreter (the one running this code: Blender's own
under Blender) that imports this package and nothing of Blender, and answers requests on its
standard input: set up a pair, solve a shape of it. A :class:`RemoteTransfer` stands for one
pair's ``Transfer`` in such a process: its :meth:`~RemoteTransfer.solve` takes the arguments of
:meth:`Transfer.solve <solver.Transfer.solve>` and returns what it would, bitwise (the same
arrays reach the same code), raising the ``ValueError`` or ``FloatingPointError`` the solve
raised there.

Messages are pickles, each after its length. This package may be imported under another
name in the caller (inside an extension) than in the worker (``solver``), so each side maps
the other's package name to its own when it reads a message. A worker leaves when its input
closes: a caller that is killed leaves no worker behind once its current solve ends.
"""

from __future__ import annotations

import io
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import traceback
from pathlib import Path
from typing import IO, Any

# This package's name here, and the folder a worker puts first on its path to import it as
# ``solver``.
PACKAGE = __name__.rpartition(".")[0]
PACKAGE_PARENT = str(Path(__file__).resolve().parent.parent)
WORKER_PACKAGE = "solver"

_LENGTH = struct.Struct("<Q")

# What a worker runs: this package's folder first on the path the caller had (where NumPy and
# SciPy are found), then the serving loop.
_BOOT = "import sys; sys.path[:0] = sys.argv[1:]; from solver.solve_processes import serve; serve()"


class WorkerError(RuntimeError):
    """A worker process failed outside a solve (it could not start, or it ended)."""


def write_message(stream: IO[bytes], message: Any) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(data)))
    stream.write(data)
    stream.flush()


def read_message(stream: IO[bytes], sender_package: str) -> Any:
    """The next message, its classes of ``sender_package`` read as this package's (EOFError
    when the stream has ended)."""
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        raise EOFError
    (size,) = _LENGTH.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return _Unpickler(io.BytesIO(data), sender_package).load()


class _Unpickler(pickle.Unpickler):
    def __init__(self, stream: IO[bytes], sender_package: str) -> None:
        super().__init__(stream)
        self.sender_package = sender_package

    def find_class(self, module: str, name: str) -> Any:
        sender = self.sender_package
        if module == sender or module.startswith(sender + "."):
            module = PACKAGE + module[len(sender) :]
        return super().find_class(module, name)


def serve() -> None:
    """A worker's loop: answer the requests on standard input until it closes.

    ``("setup", pair, args, kwargs)`` makes a ``Transfer(*args, **kwargs)`` for ``pair``
    (answered only if it fails); ``("solve", job, pair, args, kwargs)`` answers
    ``("result", job, TransferResult, correspondence)`` (the pair's ``correspondence`` with its
    first result only, else None) or ``("error", job, error, where)``: the solver's own
    ``ValueError`` (or subclass) or ``FloatingPointError`` itself, or, for anything else, a
    :class:`WorkerError` with the traceback.
    """
    from .stretch_transfer import Transfer

    # The caller decides when to stop: an interrupt in its terminal is its to handle.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    requests, answers = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing printed may land among the answers
    caller = read_message(requests, WORKER_PACKAGE)  # the caller's package name
    transfers: dict[Any, Transfer | BaseException] = {}
    answered: set[Any] = set()  # pairs whose correspondence the caller has
    while True:
        try:
            request = read_message(requests, caller)
        except EOFError:
            return
        if request[0] == "setup":
            _, pair, args, kwargs = request
            try:
                transfers[pair] = Transfer(*args, **kwargs)
            except (ValueError, FloatingPointError) as error:
                transfers[pair] = error  # the pair's solves answer it
            continue
        _, job, pair, args, kwargs = request
        transfer = transfers[pair]
        try:
            if isinstance(transfer, BaseException):
                raise transfer
            result = transfer.solve(*args, **kwargs)
            correspondence = None if pair in answered else transfer.correspondence
            answered.add(pair)
            answer = ("result", job, result, correspondence)
        except (ValueError, FloatingPointError) as error:
            answer = ("error", job, error, "")
        except Exception as error:
            answer = ("error", job, WorkerError(repr(error)), traceback.format_exc())
        write_message(answers, answer)


class SolveProcess:
    """One worker process; :meth:`transfer` makes a pair's :class:`RemoteTransfer` in it.

    Requests from several threads are taken one at a time; a worker solves one shape at once.
    """

    def __init__(self) -> None:
        # A worker is one of several processes on the cores: one thread of linear algebra each
        # (the solver's answers do not depend on it: solver/matrices_3x3.py).
        environment = dict(os.environ)
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            environment[name] = "1"
        paths = [PACKAGE_PARENT, *(p for p in sys.path if p)]
        self._process = subprocess.Popen(
            [sys.executable, "-c", _BOOT, *paths],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=environment,
            start_new_session=sys.platform != "win32",
        )
        self._lock = threading.Lock()
        self._pairs: set[Any] = set()
        self._next_job = 0
        write_message(self._process.stdin, PACKAGE)

    def transfer(self, pair: Any, *args: Any, **kwargs: Any) -> RemoteTransfer:
        """Pair ``pair``'s ``Transfer(*args, **kwargs)`` in this worker (set up once per
        ``pair``, when first solved)."""
        return RemoteTransfer(self, pair, args, kwargs)

    def _solve(self, remote: RemoteTransfer, args: tuple, kwargs: dict) -> Any:
        with self._lock:
            try:
                if remote.pair not in self._pairs:
                    write_message(
                        self._process.stdin, ("setup", remote.pair, remote.args, remote.kwargs)
                    )
                    self._pairs.add(remote.pair)
                job, self._next_job = self._next_job, self._next_job + 1
                write_message(self._process.stdin, ("solve", job, remote.pair, args, kwargs))
                answer = read_message(self._process.stdout, WORKER_PACKAGE)
            except (OSError, EOFError) as error:
                code = self._process.poll()
                raise WorkerError(f"a solve process ended (exit code {code})") from error
        if answer[0] == "result":
            if answer[3] is not None:
                remote.correspondence = answer[3]
            return answer[2]
        _, _, error, where = answer
        if where:
            error.add_note(where)
        raise error

    def close(self) -> None:
        """Let the worker leave (at once, if it is solving: its answer is not wanted)."""
        try:
            self._process.stdin.close()
        except OSError:
            pass
        try:
            self._process.wait(timeout=0 if self._lock.locked() else 2)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._process.stdout.close()


class RemoteTransfer:
    """A pair's ``Transfer`` in a :class:`SolveProcess`."""

    def __init__(self, process: SolveProcess, pair: Any, args: tuple, kwargs: dict) -> None:
        self.process, self.pair, self.args, self.kwargs = process, pair, args, kwargs
        # The worker's ``Transfer.correspondence``, once a solve has answered (None before,
        # and for a target of the source's own topology).
        self.correspondence = None

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        """:meth:`Transfer.solve <solver.Transfer.solve>` in the worker."""
        return self.process._solve(self, args, kwargs)
