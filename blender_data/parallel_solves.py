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

import os
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..solver import Transfer, TransferResult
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


class RunningSolves:
    """Jobs being solved on worker threads; :meth:`results` waits and returns them in order.

    With one worker the jobs are solved on the calling thread, on the pairs' own ``Transfer``
    objects (what later solves of the same pair, a Ratio slider, reuse).
    """

    def __init__(self, jobs: Sequence[SolveJob], workers: int) -> None:
        self.jobs = list(jobs)
        self.workers = max(1, min(int(workers), len(self.jobs) or 1))
        self._cancelled = threading.Event()
        self._local = threading.local()
        self._lock = threading.Lock()
        self._done = 0
        self._futures: list[Future] = []
        self._pool: ThreadPoolExecutor | None = None

    @property
    def total(self) -> int:
        return len(self.jobs)

    @property
    def done(self) -> int:
        """Jobs solved (or failed) so far."""
        with self._lock:
            return self._done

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
            return solver_bridge.solve(
                transfer,
                job.deformed_world,
                job.recipe.options,
                pinned=job.pair.pins,
                initial=None,
                target_name=job.pair.target_name,
                key_name=job.key_name,
            )
        finally:
            with self._lock:
                self._done += 1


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
