# SPDX-License-Identifier: GPL-3.0-or-later
"""Independent solves on every core: the keys of a Transfer All, the targets of a transfer.

Reading Blender data stays on the main thread (bpy is not thread-safe): the shapes are read
first, every solve then runs on a pool of worker threads, and the results come back in the
order of the jobs, to be checked and written on the main thread. SuperLU and NumPy's array
arithmetic release the GIL, so threads use the cores without extra Blender processes
(docs/farm.md has the measurements against processes). Each thread solves on its own sibling
of a pair's ``Transfer`` (one setup, caches of its own), so no solver state is shared between
threads and every answer is the one of a run in sequence.

The number of workers defaults to every core, within what memory allows for the largest pair
(:func:`default_workers`).
"""

from __future__ import annotations

import itertools
import os
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..solver import Transfer, TransferResult
from ..solver.solve_processes import RemoteTransfer, SolveProcess, WorkerError
from . import solver_bridge
from .key_records import KeyRecipe
from .pairs import Pair

# Memory a worker adds per vertex of its pair: a solve's factorisations, layout and work arrays
# (bench/bench_parallel_solves.py --memory: a little less at 200k vertices, far less at 13k).
WORKER_BYTES_PER_VERTEX = 6_000
# The share of the memory available at the start that the workers may take between them.
MEMORY_SHARE = 0.5

Progress = Callable[[int, int, str], None]  # (done, total, what is being solved now)


@dataclass
class SolveJob:
    """One solve, its shapes read on the main thread."""

    pair: Pair
    recipe: KeyRecipe
    deformed_world: np.ndarray
    key_name: str

    @property
    def what(self) -> str:
        return f"'{self.key_name}' onto '{self.pair.target_name}'"


class _Solves:
    """What both ways of solving jobs at once have: the jobs, the workers, a count of done."""

    def __init__(self, jobs: Sequence[SolveJob], workers: int) -> None:
        self.jobs = list(jobs)
        self.workers = max(1, min(int(workers), len(self.jobs) or 1))
        self._cancelled = threading.Event()
        self._lock = threading.Condition()  # notified as jobs finish
        self._done = 0

    @property
    def total(self) -> int:
        return len(self.jobs)

    @property
    def done(self) -> int:
        """Jobs solved (or failed) so far."""
        with self._lock:
            return self._done


def solve_job(job: SolveJob, transfer: Transfer | RemoteTransfer) -> TransferResult:
    """One job's solve on ``transfer`` (the pair's, a sibling, or one in a solve process);
    a binding it found is noted on the pair, for the writer to keep with the target."""
    result = solver_bridge.solve(
        transfer,
        job.deformed_world,
        job.recipe.options,
        pinned=job.pair.pins,
        initial=None,
        target_name=job.pair.target_name,
        key_name=job.key_name,
    )
    if transfer.correspondence is not None and job.pair.found_correspondence is None:
        job.pair.found_correspondence = transfer.correspondence
    return result


class RunningSolves(_Solves):
    """Jobs being solved on worker threads; :meth:`results` waits and returns them in order.

    With one worker the jobs are solved on the calling thread, on the pairs' own ``Transfer``
    objects (what later solves of the same pair, a Ratio slider, reuse).
    """

    def __init__(self, jobs: Sequence[SolveJob], workers: int) -> None:
        super().__init__(jobs, workers)
        self._local = threading.local()
        self._futures: list[Future] = []
        self._pool: ThreadPoolExecutor | None = None

    @property
    def finished(self) -> bool:
        return self._pool is not None and all(f.done() for f in self._futures)

    def start(self) -> RunningSolves:
        """Hand every job to the worker threads (returns at once)."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="stretch-transfer")
            self._futures = [self._pool.submit(self._solve_on_sibling, job) for job in self.jobs]
        return self

    def cancel(self) -> None:
        """Solve nothing more: jobs not started are dropped, those running finish unseen."""
        self._cancelled.set()
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)

    def results(self, progress: Progress | None = None) -> list[TransferResult]:
        """Every job's result, in order; the first job's error (in order) is raised, after the
        others have stopped. ``progress(done, total, what)`` is called as jobs finish."""
        if self.workers == 1 and self._pool is None:
            return self._solve_here(progress)
        self.start()
        try:
            for index, future in enumerate(self._futures):
                if progress is not None:
                    progress(self.done, self.total, self.jobs[index].what)
                future.result()
        except BaseException:
            self.cancel()
            raise
        finally:
            self._pool.shutdown(wait=True)
        if progress is not None:
            progress(self.total, self.total, "")
        return [future.result() for future in self._futures]

    def _solve_here(self, progress: Progress | None) -> list[TransferResult]:
        out = []
        for index, job in enumerate(self.jobs):
            if progress is not None:
                progress(index, self.total, job.what)
            out.append(self._solve(job, job.pair.transfer))
        if progress is not None:
            progress(self.total, self.total, "")
        return out

    def _solve_on_sibling(self, job: SolveJob) -> TransferResult:
        if self._cancelled.is_set():
            raise Cancelled()
        siblings: dict[int, Transfer] = self._local.__dict__.setdefault("siblings", {})
        transfer = job.pair.transfer
        sibling = siblings.get(id(transfer))
        if sibling is None:
            sibling = siblings[id(transfer)] = transfer.sibling()
        return self._solve(job, sibling)

    def _solve(self, job: SolveJob, transfer: Transfer) -> TransferResult:
        try:
            return solve_job(job, transfer)
        finally:
            with self._lock:
                self._done += 1


class ProcessSolves(_Solves):
    """Jobs solved on this process and on worker processes: the same interface as
    :class:`RunningSolves`, and the same answers, bitwise.

    Threads share the interpreter's lock, and a solve spends much of its time in Python between
    NumPy calls; worker processes do not. One worker solves here, on the pairs' own
    ``Transfer`` objects; each other one is a :class:`~solver.solve_processes.SolveProcess`
    (a plain Python with the solver, no Blender), which makes its own setup of each pair it
    solves. The jobs, in order (pair after pair), are cut into one run per worker, so each
    worker sets up few pairs; a worker that finishes its run takes jobs from the end of the
    longest one left. Nothing of Blender is touched off the main thread.
    """

    def __init__(self, jobs: Sequence[SolveJob], workers: int) -> None:
        super().__init__(jobs, workers)
        self._results: list[TransferResult | None] = [None] * len(self.jobs)
        self._errors: list[BaseException | None] = [None] * len(self.jobs)
        cut = [len(self.jobs) * k // self.workers for k in range(self.workers + 1)]
        self._runs = [list(range(a, b)) for a, b in itertools.pairwise(cut)]
        self._processes: list[SolveProcess] = []
        self._threads: list[threading.Thread] = []
        self._stopping = False

    @property
    def finished(self) -> bool:
        return bool(self._threads) and not any(t.is_alive() for t in self._threads)

    def start(self) -> ProcessSolves:
        """Start the workers (returns at once)."""
        if self._threads:
            return self
        try:
            self._processes = [
                _started.pop() if _started else SolveProcess() for _ in range(self.workers - 1)
            ]
        except OSError:  # no process can be started here: the worker here solves them all
            self._processes = []
        stop_started_processes()  # any more than this run takes
        workers = [self._solve_here, *(self._serve(p) for p in self._processes)]
        self._threads = [
            threading.Thread(target=work, args=(index,), name=f"stretch-transfer-{index}")
            for index, work in enumerate(workers)
        ]
        for thread in self._threads:
            thread.start()
        return self

    def cancel(self) -> None:
        """Solve nothing more: the worker processes are stopped, the worker here finishes the
        job it is on unseen."""
        self._cancelled.set()
        self._stopping = True  # what the stopped processes answer now is not their jobs' own
        for process in self._processes:
            process.close()

    def results(self, progress: Progress | None = None) -> list[TransferResult]:
        """Every job's result, in order; the first job's error (in order) is raised, after the
        others have stopped. ``progress(done, total, what)`` is called as jobs finish."""
        self.start()
        try:
            with self._lock:
                while not self.finished:
                    if progress is not None:
                        progress(self._done, self.total, self._solving())
                    self._lock.wait(0.5)
        except BaseException:
            self.cancel()
            raise
        finally:
            for thread in self._threads:
                thread.join()
            for process in self._processes:
                process.close()
        errors = [e for e in self._errors if e is not None]
        for error in errors:  # a job's own error first, before any it cancelled
            if not isinstance(error, Cancelled):
                raise error
        if errors or self._cancelled.is_set():
            raise errors[0] if errors else Cancelled()
        if progress is not None:
            progress(self.total, self.total, "")
        return list(self._results)

    def _solving(self) -> str:
        left = [run[0] for run in self._runs if run]
        return self.jobs[min(left)].what if left else ""

    def _next(self, worker: int) -> int | None:
        """The next job of ``worker``'s run, or the last of the longest run left."""
        with self._lock:
            if self._cancelled.is_set():
                return None
            run = self._runs[worker]
            if run:
                return run.pop(0)
            longest = max(self._runs, key=len)
            return longest.pop() if longest else None

    def _finish(self, index: int, result=None, error: BaseException | None = None) -> None:
        with self._lock:
            self._results[index], self._errors[index] = result, error
            self._done += 1
            if error is not None:
                self._cancelled.set()
            self._lock.notify_all()

    def _work(self, worker: int, transfer_for: Callable[[Pair], object]) -> None:
        while (index := self._next(worker)) is not None:
            job = self.jobs[index]
            try:
                result = solve_job(job, transfer_for(job.pair))
            except BaseException as error:
                # A job that failed by itself keeps its error, even after another one failed.
                stopped = self._stopping and isinstance(error.__cause__, WorkerError)
                self._finish(index, error=Cancelled() if stopped else error)
            else:
                self._finish(index, result)

    def _solve_here(self, worker: int) -> None:
        self._work(worker, lambda pair: pair.transfer)

    def _serve(self, process: SolveProcess) -> Callable[[int], None]:
        remotes: dict[int, object] = {}

        def remote(pair: Pair) -> object:
            key = id(pair)
            if key not in remotes:
                args, kwargs = solver_bridge.transfer_arguments(
                    pair.source_rest,
                    pair.target_rest,
                    pair.polygons,
                    pair.options,
                    pair.target_topology,
                )
                remotes[key] = process.transfer(key, *args, **kwargs)
            return remotes[key]

        return lambda worker: self._work(worker, remote)


# Worker processes started ahead of a run (:func:`start_processes`), for its ProcessSolves.
_started: list[SolveProcess] = []


def start_processes(workers: int | None) -> None:
    """Start the worker processes that a run of ``workers`` solves at once (None: every core)
    will take (a new process takes a moment to import the solver: it does so while the run
    reads its scene)."""
    count = default_workers(1, workers) - 1  # no pair is read yet: the cores alone
    try:
        while len(_started) < count:
            _started.append(SolveProcess())
    except OSError:
        pass  # the run solves on fewer


def stop_started_processes() -> None:
    while _started:
        _started.pop().close()


class Cancelled(Exception):
    """A job dropped by :meth:`RunningSolves.cancel` before it started."""


def default_workers(n_vertices: int, requested: int | None = None) -> int:
    """How many solves to run at once: ``requested`` (>= 1) or every core, never more than
    the cores, and as far as the memory available now holds that many workers on pairs of
    ``n_vertices`` (a worker more than the cores only costs memory: each solve is CPU-bound)."""
    cores = os.cpu_count() or 1
    wanted = min(int(requested), cores) if requested is not None and requested >= 1 else cores
    per_worker = max(int(n_vertices), 1) * WORKER_BYTES_PER_VERTEX
    available = available_memory()
    if available is None:
        return wanted
    return max(1, min(wanted, int(MEMORY_SHARE * available // per_worker)))


def available_memory() -> int | None:
    """Bytes of memory available to a new process now (None where it cannot be told)."""
    try:
        if sys.platform.startswith("linux"):
            with open("/proc/meminfo", encoding="ascii") as meminfo:
                for line in meminfo:
                    if line.startswith("MemAvailable:"):
                        return int(line.split()[1]) * 1024
        if sys.platform == "win32":
            import ctypes

            class _Status(ctypes.Structure):
                _fields_ = [  # noqa: RUF012 (ctypes reads the class attribute)
                    ("length", ctypes.c_ulong),
                    ("load", ctypes.c_ulong),
                    ("total_physical", ctypes.c_ulonglong),
                    ("available_physical", ctypes.c_ulonglong),
                    ("total_page_file", ctypes.c_ulonglong),
                    ("available_page_file", ctypes.c_ulonglong),
                    ("total_virtual", ctypes.c_ulonglong),
                    ("available_virtual", ctypes.c_ulonglong),
                    ("available_extended_virtual", ctypes.c_ulonglong),
                ]

            status = _Status()
            status.length = ctypes.sizeof(_Status)
            if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):
                return int(status.available_physical)
            return None
        # macOS and other systems: half the physical memory, for want of a free figure.
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (OSError, ValueError, AttributeError):
        return None
