# SPDX-License-Identifier: GPL-3.0-or-later
"""The one place that calls ``solver/``: options to its keywords, a ``Transfer`` cache, errors.

A :class:`~solver.Transfer` holds everything that depends only on the source rest shape, the
target rest shape and their connectivity (springs, rest lengths, factorised matrices), so one
object serves every key of a source/target pair, every move of a Ratio slider and every
quality (a per-solve setting). They are kept in a small module-level cache keyed by a digest of
exactly those inputs and the options that shape a setup: an edited mesh gets a fresh
``Transfer`` and a stale one is never used.

:func:`transfer_arguments` (with :func:`transfer_kwargs`) and :func:`solve_kwargs` alone turn
:class:`~options.TransferOptions` into the solver's arguments, for a ``Transfer`` here or in a
solve process. Solver errors are turned into the project's own here (:func:`project_error`),
naming what was being solved: a target the source does not cover into
:class:`~errors.MismatchError`, any other ``ValueError`` (values the solver refuses) into
:class:`~errors.BadOptionError`, a ``FloatingPointError`` (a numerical failure) or a solve
process that ended into :class:`~errors.NotConvergedError`.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass

import numpy as np

from ..solver import Polygons, Transfer, TransferResult, surface_correspondence
from ..solver.lru_cache import LRUCache
from ..solver.solve_processes import WorkerError
from ..solver.surface_correspondence import Correspondence, UncoveredTargetError
from .errors import BadOptionError, MismatchError, NotConvergedError, StretchTransferError
from .options import QUALITY_PRESETS, TransferOptions

# While the Ratio slider is dragged each move is solved to the fast preset's tolerance, without
# the inversion repair, and the last move again at the key's quality when the drag stops: a
# drag needs a shape for each move at once, and the key settles once the hand is still
# (bench/bench_preview_gap.py measures how far a preview is from where the key settles).
DRAG_PREVIEW = {"tolerance": QUALITY_PRESETS["fast"].tolerance, "repair_inversions": False}

# Pairs kept, and vertices kept over all of them: a pair's setup grows with its vertices and
# several large pairs would hold gigabytes. The newest pair is always kept.
CACHE_SIZE = 6
CACHE_VERTICES = 300_000


@dataclass(frozen=True)
class TargetTopology:
    """A target of its own topology: its polygons, the landmarks that tie it to the source
    (pairs of source and target vertex indices, one pair per landmark vertex group), and the
    binding kept with it (kept_bindings.py) when its ``digest`` still matches."""

    polygons: tuple[np.ndarray, np.ndarray]
    landmarks: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    kept: Correspondence | None = None
    digest: str = ""

    def digest_parts(self) -> tuple:
        return (*self.polygons, *(ids for pair in self.landmarks for ids in pair))


def binding_digest(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    polygons: tuple[np.ndarray, np.ndarray],
    topology: TargetTopology,
) -> str:
    """What a target's binding to the source depends on: both rest shapes (world space), both
    meshes' faces, the landmarks and how the correspondence is found."""
    parts = (source_rest, target_rest, *polygons, *topology.digest_parts())
    return _digest(*parts, f"correspondence {surface_correspondence.VERSION}").hex()


def transfer_kwargs(options: TransferOptions) -> dict:
    """The solver's keyword arguments for a ``Transfer`` made with ``options``: what shapes the
    springs and the factorisations, and nothing else, so that one setup serves every ratio,
    method and quality of a pair."""
    return {
        "bending": options.bending,
        "internal": options.internal,
        "keep_static": options.keep_static,
    }


def transfer_arguments(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    polygons: tuple[np.ndarray, np.ndarray],
    options: TransferOptions,
    target_topology: TargetTopology | None = None,
) -> tuple[tuple, dict]:
    """The arguments and keywords of the pair's ``Transfer``, here or in a solve process;
    ``target_topology`` is the target's own, when it is another."""
    kwargs = transfer_kwargs(options)
    if target_topology is not None:
        kwargs["target_faces"] = Polygons(*target_topology.polygons)
        if target_topology.kept is not None:
            kwargs["correspondence"] = target_topology.kept
        elif target_topology.landmarks:
            kwargs["landmarks"] = list(target_topology.landmarks)
    return (source_rest, target_rest, Polygons(*polygons)), kwargs


def project_error(
    error: Exception, sentence: str, target_name: str, key_name: str
) -> StretchTransferError:
    """The project's error for a solver's ``error``; ``sentence`` says what could not be done
    ("Cannot solve key 'Smile' on 'Hero'")."""
    message = f"{sentence}: {error}"
    if isinstance(error, UncoveredTargetError):
        return MismatchError(message)
    if isinstance(error, ValueError):
        return BadOptionError(message)
    if isinstance(error, WorkerError):
        message += " before it answered (out of memory, or killed); nothing was written"
    return NotConvergedError(message, None, target_name, key_name)


# What a solver call may raise that project_error turns into the project's own.
SOLVER_ERRORS = (ValueError, FloatingPointError, WorkerError)


def solve_kwargs(options: TransferOptions, preview: bool) -> dict:
    """The solver's keyword arguments for one ``Transfer.solve`` made with ``options``."""
    return {
        "ratio": options.ratio,
        "method": options.method,
        "tolerance": options.preset.tolerance,
        "max_iterations": options.preset.max_iterations,
        **(DRAG_PREVIEW if preview else {}),
    }


@dataclass
class CacheStatistics:
    hits: int = 0
    misses: int = 0


_cache: LRUCache[bytes, Transfer] = LRUCache(
    CACHE_SIZE, weight=lambda transfer: transfer.n_vertices, budget=CACHE_VERTICES
)
statistics = CacheStatistics()
# The answers below are remembered from the main thread and from the Ratio slider's worker.
_answers_lock = threading.Lock()


def pair_transfer(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    polygons: tuple[np.ndarray, np.ndarray],
    options: TransferOptions,
    pair_name: str,
    target_name: str,
    target_topology: TargetTopology | None = None,
) -> Transfer:
    """The cached ``Transfer`` for these rest shapes, connectivity and options (built if new).

    ``pair_name`` ("from 'Head' onto 'Head.001'") and ``target_name`` only name the pair in
    error messages; ``target_topology`` is the target's own, when it is another.
    """
    other = () if target_topology is None else target_topology.digest_parts()
    shaping = repr(sorted(transfer_kwargs(options).items()))
    digest = _digest(source_rest, target_rest, *polygons, *other, shaping)
    transfer = _cache.get(digest)
    if transfer is not None:
        statistics.hits += 1
        return transfer
    statistics.misses += 1
    args, kwargs = transfer_arguments(source_rest, target_rest, polygons, options, target_topology)
    try:
        transfer = Transfer(*args, **kwargs)
    except SOLVER_ERRORS as error:
        sentence = f"Cannot set up the transfer {pair_name}"
        raise project_error(error, sentence, target_name, "") from error
    # The limits as they are now (tests lower CACHE_VERTICES to watch a pair being dropped).
    _cache.size, _cache.budget = CACHE_SIZE, CACHE_VERTICES
    return _cache.put(digest, transfer)


def solve(
    transfer: Transfer,
    deformed: np.ndarray,
    options: TransferOptions,
    *,
    pinned: np.ndarray | None,
    initial: np.ndarray | None,
    target_name: str,
    key_name: str,
    previous: TransferResult | None = None,
    preview: bool = False,
) -> TransferResult:
    """``transfer.solve(...)`` with ``options``, solver errors turned into the project's own.

    ``target_name`` and ``key_name`` name the solve in error messages; ``preview`` solves as a
    slider drag does (``DRAG_PREVIEW``).
    """
    what = f"key '{key_name}' on '{target_name}'"
    try:
        return transfer.solve(
            deformed,
            pinned=pinned,
            initial=initial,
            previous=previous,
            **solve_kwargs(options, preview),
        )
    except SOLVER_ERRORS as error:
        raise project_error(error, f"Cannot solve {what}", target_name, key_name) from error


# The last float64 answer of each transferred key, in world space. The key itself holds
# float32, and a warm start rounded to float32 starts far above the solver's tolerance on
# small expressions: the slider starts from this instead, while the key still holds it. The
# whole result is kept: passed back as ``previous=``, its correction over its gradient-transfer
# guess is the better start for a pose (bench/bench_ratio_slider.py).
ANSWERS_KEPT = 32
_answers: LRUCache[tuple[str, str], TransferResult] = LRUCache(ANSWERS_KEPT)


def remember_answer(target_name: str, key_name: str, result: TransferResult) -> None:
    with _answers_lock:
        _answers.put((target_name, key_name), result)


def recall_answer(
    target_name: str, key_name: str, stored: np.ndarray
) -> tuple[np.ndarray, TransferResult | None]:
    """The remembered answer and its result if ``stored`` (the key read back, world space)
    still matches it to float32 precision, else ``stored`` itself and None."""
    with _answers_lock:
        remembered = _answers.peek((target_name, key_name))
    if remembered is None or remembered.positions.shape != stored.shape:
        return stored, None
    answer = remembered.positions
    size = float(np.ptp(answer, axis=0).max()) or 1.0
    if np.abs(answer - stored).max() <= 1e-5 * size:
        return answer, remembered
    return stored, None


def clear_cache() -> None:
    """Forget every cached ``Transfer`` (on file load and when the extension is disabled)."""
    _cache.clear()
    _answers.clear()


def cached_pairs() -> int:
    return len(_cache)


def _digest(*parts) -> bytes:
    digest = hashlib.blake2b(digest_size=20)
    for part in parts:
        if isinstance(part, np.ndarray):
            digest.update(str((part.dtype.str, part.shape)).encode())
            digest.update(np.ascontiguousarray(part).tobytes())
        else:
            digest.update(str(part).encode())
    return digest.digest()
