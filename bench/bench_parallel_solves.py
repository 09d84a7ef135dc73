# SPDX-License-Identifier: GPL-3.0-or-later
"""Independent solves on every core: threads against processes, at the solver's level.

    python bench/bench_parallel_solves.py                 # 28 keys, 1 and 2 workers, both ways
    python bench/bench_parallel_solves.py --memory        # peak memory per worker, 13k and 200k
                                                          # (bench/results/parallel_memory.json)

The keys: the ten ICT-FaceKit expressions onto identities A and C and the four MakeHuman
expression units onto bodies 1 and 2 (28 independent solves on 4 source/target pairs), dealt
to the workers in turn. Threads share one process (SuperLU and NumPy's array arithmetic release
the GIL) and one setup per pair: each thread solves on its own ``Transfer.sibling()``, as the
extension does. Processes are spawned Python interpreters that import the solver and set each
pair up again (inside Blender they would be extra Blender instances). Either way no solver state
is shared between workers, and every answer must be bitwise the one of the sequential run; the
script checks that. Seconds count the setups too (threads: one per pair, before the solves).
Rounds alternate the modes, since this machine drifts. Writes bench/results/parallel_solves.json.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import statistics
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from cases import ict, makehuman  # noqa: E402

from solver import Transfer  # noqa: E402


def keys():
    """The 28 independent keys, each (pair name, case)."""
    out = [(c.name.split("->")[1], c) for c in ict(subjects=(0, 2))]
    out += [(c.name.split(" ")[-1], c) for c in makehuman(targets=(1, 2), poses=False)]
    return out


class Worker:
    """One process's ``Transfer`` objects, one per source/target pair, built on first use."""

    def __init__(self) -> None:
        self.pairs: dict[str, Transfer] = {}

    def solve(self, pair: str, case) -> np.ndarray:
        t = self.pairs.get(pair)
        if t is None:
            t = self.pairs[pair] = Transfer(case.source_rest, case.target_rest, case.faces)
        return t.solve(case.source_deformed).positions


def run_threads(jobs, workers: int) -> list[np.ndarray]:
    """Every pair set up once, then every key solved, all on ``workers`` threads taking the next
    piece of work as they come free; each thread solves on its own siblings."""
    local = threading.local()
    with ThreadPoolExecutor(workers) as pool:
        setups = {}
        for pair, case in jobs:
            if pair not in setups:
                setups[pair] = pool.submit(Transfer, case.source_rest, case.target_rest, case.faces)

        def solve(pair, case):
            siblings = local.__dict__.setdefault("siblings", {})
            if pair not in siblings:
                siblings[pair] = setups[pair].result().sibling()
            return siblings[pair].solve(case.source_deformed).positions

        return [f.result() for f in [pool.submit(solve, pair, case) for pair, case in jobs]]


_process_jobs: list = []


def _process_share(indices: list[int]) -> list[np.ndarray]:
    global _process_jobs
    if not _process_jobs:
        _process_jobs = keys()
    worker = Worker()
    return [worker.solve(*_process_jobs[i]) for i in indices]


def run_processes(jobs, workers: int, pool: ProcessPoolExecutor) -> list[np.ndarray]:
    shares = [list(range(len(jobs)))[w::workers] for w in range(workers)]
    results = list(pool.map(_process_share, shares))
    return _interleave(results, len(jobs), workers)


def _interleave(results, n: int, workers: int) -> list[np.ndarray]:
    out = [None] * n
    for w, share in enumerate(results):
        for k, positions in enumerate(share):
            out[w + k * workers] = positions
    return out


def peak_memory_per_worker() -> dict:
    """Peak resident memory of one worker solving one key at 13k and at 200k vertices."""
    from procedural_meshes import bent_tube_case

    out = {}
    for label, case in (
        ("13k (MakeHuman mouth-open)", makehuman(targets=(1,), poses=False)[0]),
        ("200k (bent tube)", bent_tube_case(200_000)),
    ):
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            out[label] = pool.submit(_peak_of_one_solve, case).result()
    return out


def _peak_of_one_solve(case) -> float:
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    Worker().solve("pair", case)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"peak_mb": after / 1024.0, "added_by_the_solve_mb": (after - before) / 1024.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--memory", action="store_true")
    parser.add_argument("--output", default=str(HERE / "results" / "parallel_solves.json"))
    args = parser.parse_args()
    if args.memory:
        peaks = json.dumps(peak_memory_per_worker(), indent=1)
        print(peaks)
        (HERE / "results" / "parallel_memory.json").write_text(peaks + "\n")
        return
    jobs = keys()
    if len(jobs) < 20:
        raise SystemExit("needs the shared ICT-FaceKit and MakeHuman data")
    ctx = multiprocessing.get_context("spawn")
    seconds: dict[str, list[float]] = {}
    reference = None
    identical = {}
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        pool.submit(_process_share, []).result()  # interpreters started before timing
        for _ in range(args.rounds):
            for mode in ("threads, 1 worker", "threads, 2 workers", "processes, 2 workers"):
                start = time.perf_counter()
                if mode.startswith("threads"):
                    result = run_threads(jobs, 1 if "1 worker" in mode else 2)
                else:
                    result = run_processes(jobs, 2, pool)
                seconds.setdefault(mode, []).append(time.perf_counter() - start)
                if reference is None:
                    reference = result
                identical[mode] = identical.get(mode, True) and all(
                    np.array_equal(a, b) for a, b in zip(reference, result, strict=True)
                )
                print(mode, f"{seconds[mode][-1]:.1f} s", flush=True)
    base = statistics.median(seconds["threads, 1 worker"])
    rows = {
        mode: {
            "median_seconds": statistics.median(s),
            "speedup": base / statistics.median(s),
            "bitwise_equal_to_sequential": identical[mode],
        }
        for mode, s in seconds.items()
    }
    print(json.dumps(rows, indent=1))
    Path(args.output).write_text(json.dumps({"keys": len(jobs), "rounds": rows}, indent=1))


if __name__ == "__main__":
    main()
