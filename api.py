# SPDX-License-Identifier: GPL-3.0-or-later
"""Stretch Transfer's scripting API: the one code path behind the panel's buttons.

Inside Blender, with the extension installed from the default repository::

    from bl_ext.user_default.stretch_transfer import api

    head, new_head = bpy.data.objects["Head"], bpy.data.objects["NewHead"]
    outcome = api.transfer_shape_key(head, "Smile", new_head)       # a key of the source
    outcome.key.name, outcome.info.relative_residual
    api.transfer_shape_key(head, bpy.data.objects["HeadPosed"], new_head)   # another object
    api.transfer_shape_key(head, None, new_head)                    # the source as evaluated now
    outcomes = api.transfer_all_shape_keys(head, new_head)          # every key, one setup
    api.set_ratio(new_head, "Smile", 1.3)                           # re-solve at another ratio
    api.bake_inbetweens(new_head, "Smile")                          # nonlinear path as keys

Every function checks its input first and raises :class:`StretchTransferError` (one of its
categories: :class:`MissingInputError`, :class:`MismatchError`, :class:`UnsafeTargetError`,
:class:`BadOptionError`, :class:`NotConvergedError`, :class:`CannotWriteError`) with a sentence
naming the problem; nothing is written to Blender then. Work happens in two phases: ``compute_*``
solve everything and return :class:`PendingShapeKey` objects without touching Blender data, and
:func:`write_shape_keys` writes them. The ``transfer_*`` functions do both, so a failure on the
tenth key of a run leaves the target as it was.

Coordinates: the source ``S``, deformed source ``S~`` and target ``T`` are read in world space
(objects may be moved, rotated and scaled differently); keys are written in the target's local
space. ``S`` and ``T`` are the meshes' Basis keys (or their vertices when they have no keys).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import bpy

from .blender_data import (
    animation_transfer,
    landmark_writer,
    mesh_checks,
    output_files,
    pairs,
    parallel_solves,
    point_cache,
    ratio_solving,
    shape_key_transfer,
    solver_bridge,
)
from .blender_data.animation_transfer import AnimationOutcome, PendingAnimation
from .blender_data.errors import (
    BadOptionError,
    CannotWriteError,
    MismatchError,
    MissingInputError,
    NotConvergedError,
    StretchTransferError,
    UnsafeTargetError,
    require,
)
from .blender_data.options import (
    DEFAULT_OPTIONS,
    DEFORMED_MODE_ITEMS,
    QUALITIES,
    QUALITY_PRESETS,
    RATIO_LIMIT,
    TRANSFER_METHODS,
    TransferOptions,
)
from .blender_data.pairs import LANDMARK_PREFIX, Deformed
from .blender_data.ratio_solving import RatioSolve
from .blender_data.record_properties import option_properties
from .blender_data.shape_key_transfer import (
    KeyFilter,
    PendingShapeKey,
    Progress,
    RunningTransfer,
    TransferOutcome,
    TransferPlan,
)
from .transfer_option_table import TRANSFER_OPTIONS, TransferOption

__all__ = [
    "DEFAULT_OPTIONS",
    "DEFORMED_MODE_ITEMS",
    "LANDMARK_PREFIX",
    "QUALITIES",
    "QUALITY_PRESETS",
    "RATIO_LIMIT",
    "TRANSFER_METHODS",
    "TRANSFER_OPTIONS",
    "AnimationOutcome",
    "BadOptionError",
    "CannotWriteError",
    "MismatchError",
    "MissingInputError",
    "NotConvergedError",
    "PendingAnimation",
    "PendingShapeKey",
    "RatioSolve",
    "RunningTransfer",
    "StretchTransferError",
    "TransferOption",
    "TransferOptions",
    "TransferOutcome",
    "TransferPlan",
    "UnsafeTargetError",
    "available_memory",
    "bake_inbetweens",
    "check_cache_paths",
    "check_frames",
    "check_output_paths",
    "check_targets",
    "claim_outputs",
    "clear_cache",
    "compute_all_shape_keys",
    "compute_animation",
    "compute_shape_key",
    "default_workers",
    "landmark_groups",
    "make_output_folders",
    "matching_shape_keys",
    "option_properties",
    "plan_all_shape_keys",
    "plan_ratio",
    "plan_shape_key",
    "remove_empty_folders",
    "remove_temporary_files",
    "save_with_caches",
    "set_landmark",
    "set_landmarks",
    "set_ratio",
    "signals_held",
    "start_solve_processes",
    "stop_solve_processes",
    "target_cache_path",
    "transfer_all_problem",
    "transfer_all_shape_keys",
    "transfer_animation",
    "transfer_problem",
    "transfer_shape_key",
    "transferred_keys",
    "write_animation",
    "write_ratio",
    "write_report",
    "write_shape_keys",
]


# -- shape keys ---------------------------------------------------------------------------------


def compute_shape_key(
    source: bpy.types.Object,
    deformed: Deformed,
    target: bpy.types.Object,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> PendingShapeKey:
    """Solve one key as :func:`transfer_shape_key` does (same parameters), writing nothing."""
    return shape_key_transfer.compute_shape_key(
        source,
        deformed,
        target,
        TransferOptions.from_keywords(keywords, options),
        name=name,
        value=value,
        depsgraph=depsgraph,
    )


def compute_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    *,
    key_filter: KeyFilter = None,
    progress: Progress | None = None,
    workers: int | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> list[PendingShapeKey]:
    """Solve the keys as :func:`transfer_all_shape_keys` does (same parameters); writes nothing."""
    return shape_key_transfer.compute_all_shape_keys(
        source,
        target,
        TransferOptions.from_keywords(keywords, options),
        key_filter=key_filter,
        progress=progress,
        workers=workers,
    )


def plan_shape_key(
    source: bpy.types.Object,
    deformed: Deformed,
    targets: bpy.types.Object | Sequence[bpy.types.Object],
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> TransferPlan:
    """Read and check one key for each of ``targets``, to solve them all at once.

    The parameters are :func:`transfer_shape_key`'s, with one target or several. Nothing is
    solved or written: ``plan.solve(workers=None, progress=None, processes=False)`` solves every
    key at once (on every core the memory allows, or ``workers`` of them: threads, or with
    ``processes`` this process and worker processes, which use the cores better; the answers
    are the same) and returns them for :func:`write_shape_keys`; ``plan.start(workers)``
    returns at once with a :class:`RunningTransfer` (``done``, ``total``, ``finished``,
    ``cancel()``, ``pending()``) for a caller that keeps its window responsive.
    """
    chosen = TransferOptions.from_keywords(keywords, options)
    return TransferPlan(
        [
            shape_key_transfer.plan_shape_key(
                source, deformed, target, chosen, name=name, value=value, depsgraph=depsgraph
            )
            for target in _as_targets(targets)
        ]
    )


def plan_all_shape_keys(
    source: bpy.types.Object,
    targets: bpy.types.Object | Sequence[bpy.types.Object],
    *,
    key_filter: KeyFilter = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> TransferPlan:
    """Read and check every key of ``source`` (that ``key_filter`` lets through) for each of
    ``targets``, to solve them all at once: as :func:`plan_shape_key`, with the parameters of
    :func:`transfer_all_shape_keys`."""
    chosen = TransferOptions.from_keywords(keywords, options)
    return TransferPlan(
        [
            plan
            for target in _as_targets(targets)
            for plan in shape_key_transfer.plan_all_shape_keys(
                source, target, chosen, key_filter=key_filter
            )
        ]
    )


def start_solve_processes(workers: int | None = None) -> None:
    """Start, ahead of a ``plan.solve(workers, processes=True)``, the worker processes it will
    take (each needs a moment to start: it starts while the caller reads its scene).
    ``workers`` as for that solve (None: every core)."""
    parallel_solves.start_processes(workers)


def stop_solve_processes() -> None:
    """Stop the worker processes :func:`start_solve_processes` started that no solve took."""
    parallel_solves.stop_started_processes()


def default_workers(n_vertices: int) -> int:
    """The solves run at once when ``workers`` is not given: every core, as far as the memory
    available now holds a worker for a pair of ``n_vertices`` vertices."""
    return parallel_solves.default_workers(n_vertices)


def _as_targets(targets) -> list[bpy.types.Object]:
    if isinstance(targets, bpy.types.Object):
        return [targets]
    return list(targets)


def write_shape_keys(pending: Sequence[PendingShapeKey]) -> list[TransferOutcome]:
    """Write computed keys onto their targets, in order; returns one outcome per key.

    Creates a Basis from the current mesh on a target without shape keys, sets every key's
    value and slider range explicitly, points relative keys at their transferred counterparts,
    carries drivers (remapped from the source to the target), and records on the target how
    each key was made (for its Ratio slider).
    """
    return shape_key_transfer.write_shape_keys(pending)


def transfer_shape_key(
    source: bpy.types.Object,
    deformed: Deformed,
    target: bpy.types.Object,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> TransferOutcome:
    """Deform ``target`` as ``deformed`` deforms ``source`` and store it as a shape key.

    Parameters
    ----------
    source : bpy.types.Object
        The source reference mesh ``S`` (its Basis key, or its vertices if it has no keys).
    deformed : bpy.types.Object, str or None
        The deformed source ``S~``: another mesh object with the source's topology (as it is
        shown, modifiers included), the name of one of the source's shape keys, or ``None`` for
        the source as evaluated now (modifiers, armature pose, shape-key mix at this frame).
    target : bpy.types.Object
        The target reference mesh ``T``, same vertex count and connectivity as the source.
    name : str, optional
        Key name; by default the source key's or the deformed object's name, or
        ``"<source> frame <n>"`` for an evaluated source.
    value : float, optional
        The key's value; by default 1.0 for a new key, unchanged for a replaced one.
    depsgraph : bpy.types.Depsgraph, optional
        For evaluated geometry; the current context's by default.
    options : TransferOptions, optional
        Every option in one object (``TransferOptions(ratio=0.5)``, or
        ``TransferOptions.from_dict(values)`` from a JSON object); the keywords change it.
    **keywords
        Each option on its own, by its name: a row of :data:`TRANSFER_OPTIONS` (``ratio``,
        ``method``, ``pin_group``...), listed with its default and meaning under "Transfer
        options" in docs/api.md. A ratio above 1 makes the key's slider range go up to 2.

    Returns
    -------
    TransferOutcome

    Raises
    ------
    StretchTransferError
        On bad input, naming it, as one of its categories: :class:`MissingInputError` (a
        shape key or vertex group that is not there), :class:`MismatchError` (non-mesh
        objects, vertex counts or connectivity that differ, meshes without faces),
        :class:`UnsafeTargetError` (a target that must not be written: linked, an override,
        sharing the source's mesh, in Edit Mode), :class:`BadOptionError` (bad option values).
    NotConvergedError
        If the solve did not converge (unless ``accept_unconverged``); it carries ``.info``.
    TypeError
        On an unknown keyword (``TransferOptions.from_dict`` raises ``BadOptionError`` instead).
    """
    pending = compute_shape_key(
        source,
        deformed,
        target,
        name=name,
        value=value,
        depsgraph=depsgraph,
        options=options,
        **keywords,
    )
    return write_shape_keys([pending])[0]


def transfer_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    *,
    key_filter: KeyFilter = None,
    progress: Progress | None = None,
    workers: int | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> list[TransferOutcome]:
    """Transfer every non-basis shape key of ``source`` onto ``target`` in one run.

    One solver setup serves all keys. Each key keeps its name, value, slider range, mute
    state, vertex group (``mask_group`` overrides it), interpolation, relative key (pointed at
    the transferred counterpart) and the drivers on its properties (variables that point at
    the source are pointed at the target). Nothing is written unless every key solved.

    Parameters
    ----------
    key_filter : str, iterable of str, or callable, optional
        Which keys: a pattern like ``"mouth*"`` (case-insensitive), a collection of key names,
        or a function ``name -> bool``. All non-basis keys by default.
    progress : callable, optional
        Called as ``progress(done, total, what)`` as keys are solved and once at the end.
    workers : int, optional
        How many keys are solved at once (threads); by default every core, as far as the
        memory holds (:func:`default_workers`). The keys are the same however many.
    options, **keywords
        The transfer options, as in :func:`transfer_shape_key`.

    Returns
    -------
    list of TransferOutcome, in the source's key order.
    """
    pending = compute_all_shape_keys(
        source,
        target,
        key_filter=key_filter,
        progress=progress,
        workers=workers,
        options=options,
        **keywords,
    )
    return write_shape_keys(pending)


def matching_shape_keys(source: bpy.types.Object, key_filter: KeyFilter = None) -> list[str]:
    """Names of the source's keys that :func:`transfer_all_shape_keys` would transfer.

    Raises :class:`StretchTransferError` as it would: no keys, a listed key missing, a pattern
    or filter that matches nothing.
    """
    pairs.require_mesh(source, "source")
    return [key.name for key in shape_key_transfer.source_keys(source, key_filter)]


def check_targets(
    source: bpy.types.Object,
    targets: Sequence[bpy.types.Object],
    deformed: bpy.types.Object | None = None,
    *,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> None:
    """Make the checks a transfer from ``source`` onto each of ``targets`` makes before it
    solves, and raise as it would; nothing is read beyond what the checks need, nothing solved.

    For a job over many targets that should fail at once rather than after solving the first
    ones: meshes with faces, vertex counts, connectivity, transforms, the vertex groups the
    options name, a deformed object (when given) against the source. Options as in
    :func:`transfer_shape_key`.
    """
    checked = TransferOptions.from_keywords(keywords, options)
    for target in targets:
        pairs.check_pair(source, target, checked, deformed)
    if deformed is not None:
        pairs.check_deformed_object(source, deformed)


def transfer_problem(
    source: bpy.types.Object | None,
    targets: Sequence[bpy.types.Object],
    deformed: Deformed = None,
    other_topology: bool = False,
) -> str | None:
    """Why :func:`transfer_shape_key` from ``source`` (``deformed`` as it takes it) onto each
    of ``targets`` cannot run, in a sentence, or None: the cheap checks only (objects, meshes,
    vertex counts unless ``other_topology``, writable targets, the deformed key or object),
    quick enough for a button's ``poll``. The transfer itself makes every check and raises."""
    problem = mesh_checks.targets_problem(
        source,
        targets,
        deformed if isinstance(deformed, bpy.types.Object) else None,
        other_topology,
    )
    problem = problem or mesh_checks.deformed_problem(source, deformed)
    return None if problem is None else str(problem)


def landmark_groups(source: bpy.types.Object, target: bpy.types.Object) -> list[str]:
    """The vertex groups that tie a target of its own topology to ``source``: those whose
    names start with :data:`LANDMARK_PREFIX` and that both meshes have. Each is the same
    feature on both (a point, a lid's rim, the line of the lips); a transfer with
    ``other_topology`` keeps them together when it binds the target to the source."""
    return pairs.landmark_names(source, target)


def set_landmark(
    source: bpy.types.Object,
    target: bpy.types.Object,
    name: str,
    source_vertices: Sequence[int],
    target_vertices: Sequence[int],
) -> str:
    """Tie ``source_vertices`` of ``source`` to ``target_vertices`` of a target of its own
    topology: the landmark pairs of ``solver.transfer(..., landmarks=...)``, as indices. It is
    written as a vertex group of one name on each mesh (``name`` with :data:`LANDMARK_PREFIX`
    before it unless it starts so; a group of that name gets these vertices instead of its
    own), so that the panel, a farm run of the saved .blend and every later transfer read it.
    Returns the groups' name. Bad indices raise :class:`BadOptionError` before anything is
    written; a changed landmark makes the next transfer bind the target again."""
    return landmark_writer.set_landmark(source, target, name, source_vertices, target_vertices)


def set_landmarks(
    source: bpy.types.Object,
    target: bpy.types.Object,
    landmarks: Mapping[str, tuple[Sequence[int], Sequence[int]]],
) -> list[str]:
    """:func:`set_landmark` for every ``name: (source_vertices, target_vertices)`` of
    ``landmarks``, all checked before any is written. Returns the groups' names."""
    return landmark_writer.set_landmarks(source, target, landmarks)


def transfer_all_problem(
    source: bpy.types.Object | None,
    targets: Sequence[bpy.types.Object],
    other_topology: bool = False,
) -> str | None:
    """Why :func:`transfer_all_shape_keys` from ``source`` onto each of ``targets`` cannot
    run, or None (the cheap checks, as :func:`transfer_problem`)."""
    problem = mesh_checks.targets_problem(
        source, targets, None, other_topology
    ) or mesh_checks.source_keys_problem(source)
    return None if problem is None else str(problem)


def check_frames(frames: range | Sequence[int]) -> range:
    """A frame range as :func:`transfer_animation` takes it (``range`` or ``(first, last)``),
    as a ``range``; a :class:`BadOptionError` if it is not one Blender can play."""
    return animation_transfer.check_frame_range(frames)


# -- the ratio slider and in-betweens ------------------------------------------------------------


def transferred_keys(target: bpy.types.Object) -> list[str]:
    """Names of the target's keys made by Stretch Transfer (those with a Ratio slider)."""
    return ratio_solving.transferred_keys(target)


def plan_ratio(
    target: bpy.types.Object,
    key_name: str,
    ratio: float,
    preview: bool = False,
    reuse: RatioSolve | None = None,
) -> RatioSolve:
    """Read everything a re-solve of ``key_name`` at ``ratio`` needs (checks included).

    ``preview`` plans the quick solve a slider drag makes: to the fast preset's tolerance,
    without the inversion repair (the worker solves the last move again at the key's quality).
    ``reuse``, the plan of the previous move of the same drag, lends its checked pair and
    deformed source, so that a move reads no mesh but the key's own shape.
    """
    return ratio_solving.plan_ratio(target, key_name, ratio, preview, reuse)


def write_ratio(solve: RatioSolve, result) -> TransferOutcome:
    """Write a finished :class:`RatioSolve` (looked up again by name: it may have run late)."""
    return ratio_solving.write_ratio(solve, result)


def set_ratio(target: bpy.types.Object, key_name: str, ratio: float) -> TransferOutcome:
    """Re-solve a transferred key at ``ratio``, starting from its current shape, and rewrite it.

    This is what the Ratio slider does: the method's own (nonlinear) interpolation between
    the target (0), the full transfer (1) and exaggerations, unlike the key's linear value.
    The cached solver setup of the pair is reused, so only the solve itself is paid for.
    """
    return ratio_solving.set_ratio(target, key_name, ratio)


def bake_inbetweens(
    target: bpy.types.Object, key_name: str, count: int = 3, progress: Progress | None = None
) -> list[bpy.types.ShapeKey]:
    """Store the key's nonlinear path as in-between keys driven by the key's own value.

    ``count`` in-betweens are solved between value 0 and 1 (at ratios ``value * ratio`` of
    the key's ratio), and further ones at the same spacing up to the key's ``slider_max``
    (and down to a negative ``slider_min``). Each holds the difference between the solved
    shape and the key's linear blend, and its value is driven by a simple-expression driver
    (a hat function of the main key's value), so dragging the main key follows the solved path
    piecewise linearly and plays back without the add-on. Baking again replaces them.
    """
    return ratio_solving.bake_inbetweens(target, key_name, count, progress)


def clear_cache() -> None:
    """Forget the cached solver setups (they are rebuilt on demand)."""
    solver_bridge.clear_cache()


# -- animation ----------------------------------------------------------------------------------


def compute_animation(
    source: bpy.types.Object,
    target: bpy.types.Object,
    frames: range | Sequence[int],
    *,
    cache_path: str | None = None,
    as_shape_keys: bool = False,
    key_prefix: str | None = None,
    progress: Progress | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> PendingAnimation:
    """Solve the animation as :func:`transfer_animation` does (same parameters), showing nothing.

    A point cache is streamed into a hidden temporary file beside ``cache_path``; call
    :func:`write_animation` to move it into place, or ``pending.discard()`` to drop it.
    """
    return animation_transfer.compute_animation(
        source,
        target,
        frames,
        TransferOptions.from_keywords(keywords, options),
        cache_path=cache_path,
        as_shape_keys=as_shape_keys,
        key_prefix=key_prefix,
        progress=progress,
    )


def target_cache_path(base: str | os.PathLike, target: bpy.types.Object) -> Path:
    """The point cache of ``target`` when several targets share one cache path ``base``:
    ``<stem>.<target>.pc2`` beside it, the target's name made safe for a file name and told
    apart from every other name (``Arm.L`` and ``Arm_L`` give two files)."""
    return point_cache.target_cache_path(Path(base), target.name)


def check_cache_paths(paths: dict[bpy.types.Object, str | os.PathLike]) -> None:
    """Raise :class:`CannotWriteError` when two targets (each to its cache path) would write
    one file, comparing paths without regard to case as Windows and macOS do."""
    by_role = {f"point cache of '{target.name}'": Path(path) for target, path in paths.items()}
    require(output_files.shared_path_problem(by_role))


def check_output_paths(paths: dict[str, str | os.PathLike]) -> None:
    """Raise :class:`CannotWriteError` unless every file can be written: ``paths`` maps what
    each file is ("output", "report", "point cache of 'Arm'") to its path. Each folder must
    exist, no path may be a folder or another's file, and a file must be creatable in each
    folder (one is made and removed). For a job that must not fail after hours of solving."""
    checked = {what: Path(path) for what, path in paths.items()}
    for what, path in checked.items():
        require(output_files.path_problem(path, what))
    require(output_files.shared_path_problem(checked))


def make_output_folders(paths: dict[str, str | os.PathLike]) -> list[Path]:
    """Make the missing folders of the files a run writes (what each is, to its path), as a
    farm's job would; returns those made, for :func:`remove_empty_folders` when the run fails."""
    return output_files.make_folders({what: Path(path) for what, path in paths.items()})


def remove_empty_folders(folders: Sequence[Path]) -> None:
    """Remove the folders :func:`make_output_folders` made that are still empty."""
    output_files.remove_empty_folders(folders)


def available_memory() -> int | None:
    """Bytes of memory available to a new process now (None where it cannot be told): what
    a job run sizes its task processes by."""
    return parallel_solves.available_memory()


def signals_held() -> AbstractContextManager[list[int]]:
    """SIGINT and SIGTERM wait while the ``with`` block runs, then act as they would have
    (it yields the list of those that came). Every file this API writes is made and renamed
    under it; a script's own steps that must finish together can use it too."""
    return output_files.signals_held()


def claim_outputs(paths: dict[str, str | os.PathLike]) -> AbstractContextManager[None]:
    """Hold the files a run writes (what each is, to its path) for this process while the
    ``with`` block runs: another run writing one of them meanwhile is refused with
    :class:`CannotWriteError`, and hidden files an earlier, killed run left beside them are
    removed. The hold ends with the process, however it ends."""
    return output_files.claimed({what: Path(path) for what, path in paths.items()})


def save_with_caches(
    path: str | os.PathLike, animations: Sequence[PendingAnimation] = (), *, keep_backup=False
) -> Path:
    """Save the open file as ``path``, with the point caches of ``animations`` (written with
    ``move_cache=False``), all together or not at all.

    Every file is written under a hidden temporary name beside its final one, then all are
    renamed into place; files already there are set aside and removed only once every new one
    is in place. On any failure, or SIGINT or SIGTERM meanwhile, the folders are left as they
    were (no new file, no hidden one). The open file stays the one it was (a copy is saved).
    ``keep_backup`` keeps the file ``path`` replaces as ``<path>1`` (``scene.blend1``, as
    Blender does when it saves over a file). Raises :class:`CannotWriteError`.
    """
    path = Path(path)
    caches = [a.cache for a in animations if a.cache is not None and not a.cache.committed]
    placements = [(cache.finish(), cache.path) for cache in caches]
    placements.append((output_files.save_blend_copy(path), path))
    output_files.commit(placements, backup=path if keep_backup else None)
    for cache in caches:
        cache.committed = True
    return path


def remove_temporary_files() -> None:
    """Remove every hidden temporary file this session made and has not renamed into place or
    removed yet: a partial point cache, a .blend being saved. A script stopped part way (an
    exception, a signal) calls it on its way out; ``batch.py`` does."""
    output_files.remove_temporaries()


def write_report(path: str | os.PathLike, report: dict) -> None:
    """Write ``report`` (plain types) as JSON at ``path``, whole or not at all (a hidden
    temporary file renamed into place). Raises ``OSError`` when it cannot be written."""
    output_files.write_json(Path(path), report)


def write_animation(pending: PendingAnimation, *, move_cache: bool = True) -> AnimationOutcome:
    """Move a computed point cache into place and attach its Mesh Cache modifier to the
    target, or write the per-frame shape keys; returns what was written.

    ``move_cache=False`` attaches the modifier but leaves the file hidden until
    ``pending.move_cache()`` (``batch.py`` saves its .blend first, then moves every file).
    """
    return animation_transfer.commit_animation(pending, move_cache)


def transfer_animation(
    source: bpy.types.Object,
    target: bpy.types.Object,
    frames: range | Sequence[int],
    *,
    cache_path: str | None = None,
    as_shape_keys: bool = False,
    key_prefix: str | None = None,
    progress: Progress | None = None,
    options: TransferOptions | None = None,
    **keywords: Any,
) -> AnimationOutcome:
    """Transfer the source's animation over ``frames`` onto ``target``.

    Each frame's evaluated source (armature, modifiers, shape-key animation) is one deformed
    source; one solver setup serves the range and each frame starts from the previous answer.
    Rest shapes and the target's placement are taken as they are at the first frame.

    Parameters
    ----------
    frames : range or (first, last)
        Whole frames, both ends included for a pair: ``(1, 48)`` or ``range(1, 49)``.
    cache_path : str, optional
        The ``.pc2`` file to write (replaced if it exists); by default ``<target>.pc2`` beside
        the saved .blend file. The target gets a Mesh Cache modifier named
        ``"Stretch Transfer Cache"`` (first in its stack, reused on later runs) playing it from
        the first frame; ``mask_group`` becomes the modifier's vertex group.
    as_shape_keys : bool, default False
        Instead of a cache, one shape key per frame named ``"<key_prefix> <frame>"`` (by default
        ``"<source> frame <frame>"``), keyed 1 at its frame and 0 at its neighbours.
    progress : callable, optional
        ``progress(done, total, what)`` before each frame and once at the end.
    options, **keywords
        The transfer options, as in :func:`transfer_shape_key` (``replace`` acts on the
        per-frame keys).

    Returns
    -------
    AnimationOutcome
        ``reports`` (one :class:`~blender_data.animation_transfer.FrameReport` per frame),
        ``seconds``, ``frames_per_second``, and ``cache_path`` and ``modifier`` or ``keys``.

    Raises
    ------
    StretchTransferError, NotConvergedError
        As :func:`transfer_shape_key`, and for a bad frame range or an unwritable cache; the
        scene is left as it was (frame included) and no cache file is left behind.
    """
    pending = compute_animation(
        source,
        target,
        frames,
        cache_path=cache_path,
        as_shape_keys=as_shape_keys,
        key_prefix=key_prefix,
        progress=progress,
        options=options,
        **keywords,
    )
    return write_animation(pending)
