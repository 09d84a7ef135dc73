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

Every function checks its input first and raises :class:`StretchTransferError` with a sentence
naming the problem; nothing is written to Blender then. Work happens in two phases: ``compute_*``
solve everything and return :class:`PendingShapeKey` objects without touching Blender data, and
:func:`write_shape_keys` writes them. The ``transfer_*`` functions do both, so a failure on the
tenth key of a run leaves the target as it was.

Coordinates: the source ``S``, deformed source ``S~`` and target ``T`` are read in world space
(objects may be moved, rotated and scaled differently); keys are written in the target's local
space. ``S`` and ``T`` are the meshes' Basis keys (or their vertices when they have no keys).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypedDict, Unpack

import bpy
import numpy as np

from .operators import (
    animation_transfer,
    key_drivers,
    mesh_arrays,
    mesh_checks,
    shape_key_writer,
    solver_bridge,
    transfer_records,
)
from .operators.mesh_checks import require
from .operators.shape_key_writer import KeySettings
from .operators.solver_bridge import QUALITIES, TRANSFER_METHODS, SolverOptions
from .operators.transfer_errors import NotConvergedError, StretchTransferError
from .operators.transfer_records import KeyRecipe
from .solver import Transfer, TransferInfo, TransferResult

__all__ = [
    "DEFAULT_OPTIONS",
    "QUALITIES",
    "TRANSFER_METHODS",
    "NotConvergedError",
    "PendingShapeKey",
    "RatioSolve",
    "StretchTransferError",
    "TransferOptions",
    "TransferOutcome",
    "bake_inbetweens",
    "clear_cache",
    "compute_all_shape_keys",
    "compute_shape_key",
    "plan_ratio",
    "set_ratio",
    "transfer_all_shape_keys",
    "transfer_shape_key",
    "transferred_keys",
    "write_ratio",
    "write_shape_keys",
]


class TransferOptions(TypedDict, total=False):
    """The options every transfer takes (documented in :func:`transfer_shape_key`)."""

    replace: bool
    ratio: float
    method: str
    quality: str
    keep_static: bool
    pin_group: str | None
    mask_group: str | None
    bending: bool
    internal: bool
    accept_unconverged: bool


DEFAULT_OPTIONS: TransferOptions = {
    "replace": False,
    "ratio": 1.0,
    "method": "stretch",
    "quality": "balanced",
    "keep_static": True,
    "pin_group": None,
    "mask_group": None,
    "bending": True,
    "internal": True,
    "accept_unconverged": False,
}

Deformed = bpy.types.Object | str | None
KeyFilter = str | Iterable[str] | Callable[[str], bool] | None
Progress = Callable[[int, int, str], None]  # (done, total, what is being solved now)


@dataclass
class TransferOutcome:
    """One written key.

    Attributes
    ----------
    key : bpy.types.ShapeKey
        The key on the target (its ``name`` may carry a ``.001`` suffix if the name was taken).
    info : solver.TransferInfo
        The solver's report: ``converged``, ``relative_residual``, ``iterations``,
        ``inverted_triangles``, ``seconds``, ``warnings``; ``info.as_dict()`` for JSON.
    target : bpy.types.Object
    warnings : list of str
        The solver's warnings and the add-on's own (e.g. a vertex group the target lacks).
    """

    key: bpy.types.ShapeKey
    info: TransferInfo
    target: bpy.types.Object
    warnings: list[str] = field(default_factory=list)


@dataclass
class PendingShapeKey:
    """A solved key not yet written: what :func:`write_shape_keys` needs."""

    target: bpy.types.Object
    name: str
    replace: bool
    local_positions: np.ndarray  # (n, 3) float32, the target's local space
    info: TransferInfo
    recipe: KeyRecipe
    settings: KeySettings
    value_if_new: float = 1.0
    source_key_name: str | None = None  # the source key it came from (Transfer All)
    relative_to: str | None = None  # the source key it is relative to; None: the Basis
    copy_drivers: bool = False
    warnings: list[str] = field(default_factory=list)
    move_slider: bool = True  # set the record's Ratio slider to the solved ratio


@dataclass
class _Pair:
    """A checked source/target pair with its (cached) solver setup."""

    source: bpy.types.Object
    target: bpy.types.Object
    transfer: Transfer
    source_rest: np.ndarray  # world
    target_matrix: np.ndarray
    pins: np.ndarray | None
    target_name: str  # for messages from a solve running off the main thread

    @property
    def n_vertices(self) -> int:
        return len(self.source_rest)


# -- computing (nothing is written) ------------------------------------------------------------


def compute_shape_key(
    source: bpy.types.Object,
    deformed: Deformed,
    target: bpy.types.Object,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
    **options: Unpack[TransferOptions],
) -> PendingShapeKey:
    """Solve one key as :func:`transfer_shape_key` does (same parameters), writing nothing."""
    options = _complete(options)
    recipe = _recipe(source, deformed, options, depsgraph)
    pair = _prepare_pair(source, target, recipe)
    name = _default_name(recipe) if name is None else name
    require(shape_key_writer.name_problem(target, name, options["replace"]))
    _check_group(target, options["mask_group"], "mask group")
    deformed_world, warnings = _read_deformed(pair, recipe, depsgraph)
    result = _solve(pair, recipe, deformed_world, initial=None, key_name=name)
    settings = _slider_settings(target, name, options["replace"], recipe.ratio)
    settings.vertex_group = options["mask_group"]
    settings.value = value
    return PendingShapeKey(
        target=target,
        name=name,
        replace=options["replace"],
        local_positions=_to_local(pair, result),
        info=result.info,
        recipe=recipe,
        settings=settings,
        warnings=warnings + list(result.info.warnings),
    )


def compute_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    *,
    key_filter: KeyFilter = None,
    progress: Progress | None = None,
    **options: Unpack[TransferOptions],
) -> list[PendingShapeKey]:
    """Solve the keys as :func:`transfer_all_shape_keys` does (same parameters); writes nothing."""
    options = _complete(options)
    require(mesh_checks.object_problem(source, "source"))
    key_blocks = _source_keys(source, key_filter)
    recipe = _recipe(source, key_blocks[0].name, options, None)
    pair = _prepare_pair(source, target, recipe)  # one setup serves every key
    mask_group = options["mask_group"]
    _check_group(target, mask_group, "mask group")
    reference = source.data.shape_keys.reference_key
    pending = []
    for done, key_block in enumerate(key_blocks):
        if progress is not None:
            progress(done, len(key_blocks), f"'{key_block.name}' onto '{target.name}'")
        require(shape_key_writer.name_problem(target, key_block.name, options["replace"]))
        key_recipe = dataclasses.replace(recipe, deformed_key=key_block.name)
        deformed_world, warnings = _read_deformed(pair, key_recipe, None)
        result = _solve(pair, key_recipe, deformed_world, initial=None, key_name=key_block.name)
        group = mask_group or key_block.vertex_group
        if group and group not in target.vertex_groups:
            warnings.append(
                f"key '{key_block.name}' is limited to vertex group '{group}', "
                f"which '{target.name}' does not have"
            )
        settings = KeySettings(
            value=key_block.value,
            slider_min=key_block.slider_min,
            slider_max=key_block.slider_max,
            mute=key_block.mute,
            vertex_group=group,
            interpolation=key_block.interpolation,
        )
        relative = key_block.relative_key
        pending.append(
            PendingShapeKey(
                target=target,
                name=key_block.name,
                replace=options["replace"],
                local_positions=_to_local(pair, result),
                info=result.info,
                recipe=key_recipe,
                settings=settings,
                source_key_name=key_block.name,
                relative_to=None if relative in (None, reference) else relative.name,
                copy_drivers=True,
                warnings=warnings + list(result.info.warnings),
            )
        )
    if progress is not None:
        progress(len(key_blocks), len(key_blocks), f"onto '{target.name}'")
    return pending


# -- writing ------------------------------------------------------------------------------------


def write_shape_keys(pending: Sequence[PendingShapeKey]) -> list[TransferOutcome]:
    """Write computed keys onto their targets, in order; returns one outcome per key.

    Creates a Basis from the current mesh on a target without shape keys, sets every key's
    value and slider range explicitly, points relative keys at their transferred counterparts,
    carries drivers (remapped from the source to the target), and records on the target how
    each key was made (for its Ratio slider).
    """
    outcomes: list[TransferOutcome] = []
    by_target: dict[bpy.types.Object, list[PendingShapeKey]] = {}
    for item in pending:
        by_target.setdefault(item.target, []).append(item)
    for target, items in by_target.items():
        outcomes += _write_target(target, items)
    return outcomes


def _write_target(target: bpy.types.Object, items: list[PendingShapeKey]) -> list[TransferOutcome]:
    reference = shape_key_writer.ensure_basis(target)
    written = []
    name_maps: dict[bpy.types.Object, dict[str, str]] = {}
    for item in items:
        key, created = shape_key_writer.write_shape_key(
            target, item.name, item.local_positions, replace=item.replace
        )
        settings = item.settings
        if created and settings.value is None:
            settings = dataclasses.replace(settings, value=item.value_if_new)
        shape_key_writer.apply_key_settings(key, settings)
        if item.source_key_name is not None:
            source = item.recipe.source
            source_reference = source.data.shape_keys.reference_key.name
            names = name_maps.setdefault(source, {source_reference: reference.name})
            names[item.source_key_name] = key.name
        written.append((item, key))
    key_blocks = target.data.shape_keys.key_blocks
    for item, key in written:
        if item.relative_to is None:
            continue
        names = name_maps.get(item.recipe.source, {})
        relative = names.get(item.relative_to, item.relative_to)
        key.relative_key = key_blocks.get(relative, reference)
    for source, names in name_maps.items():
        if any(item.copy_drivers for item in items if item.recipe.source == source):
            id_map = {
                source: target,
                source.data: target.data,
                source.data.shape_keys: target.data.shape_keys,
            }
            key_drivers.copy_key_drivers(
                source.data.shape_keys, target.data.shape_keys, names, id_map
            )
    outcomes = []
    for item, key in written:
        transfer_records.store_recipe(
            target, key.name, item.recipe, "; ".join(item.warnings), item.move_slider
        )
        outcomes.append(TransferOutcome(key, item.info, target, list(item.warnings)))
    shape_key_writer.tag_changed(target)
    return outcomes


# -- one call each ------------------------------------------------------------------------------


def transfer_shape_key(
    source: bpy.types.Object,
    deformed: Deformed,
    target: bpy.types.Object,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
    **options: Unpack[TransferOptions],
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
    replace : bool, default False
        Overwrite a key of that name (it keeps its place, drivers and value); otherwise a taken
        name gets a ``.001`` suffix.
    ratio : float, default 1.0
        0 gives the target, 1 the full transfer, above 1 exaggerates; in [-10, 10]. Above 1
        the key's slider range goes up to 2.
    method : {"stretch", "deformation_gradient", "offset"}, default "stretch"
        Stretch ratios (this method), deformation gradients, or the plain offset copy.
    quality : {"fast", "balanced", "precise"}, default "balanced"
        Solver tolerance 1e-3 / 3e-5 / 1e-6, with iteration caps 300 / 1000 / 5000.
    keep_static : bool, default True
        Vertices the source does not move keep their target positions exactly.
    pin_group : str, optional
        A target vertex group held at the target's rest shape (partial weights hold softly).
    mask_group : str, optional
        A target vertex group the key is limited to (the key's ``vertex_group``).
    bending, internal : bool, default True
        Bending springs across interior edges; internal springs through closed volumes.
    accept_unconverged : bool, default False
        Write the key even if the solver stopped before its tolerance (it raises otherwise).

    Returns
    -------
    TransferOutcome

    Raises
    ------
    StretchTransferError
        On bad input (naming it): non-mesh objects, vertex counts or connectivity that differ,
        meshes without faces, missing keys or vertex groups, bad option values.
    NotConvergedError
        If the solve did not converge (unless ``accept_unconverged``); it carries ``.info``.
    TypeError
        On an unknown keyword.
    """
    pending = compute_shape_key(
        source, deformed, target, name=name, value=value, depsgraph=depsgraph, **options
    )
    return write_shape_keys([pending])[0]


def transfer_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    *,
    key_filter: KeyFilter = None,
    progress: Progress | None = None,
    **options: Unpack[TransferOptions],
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
        Called as ``progress(done, total, what)`` before each key is solved and once at the end.
    **options
        ``replace``, ``ratio``, ``method``, ``quality``, ``keep_static``, ``pin_group``,
        ``mask_group``, ``bending``, ``internal``, ``accept_unconverged``: as in
        :func:`transfer_shape_key`.

    Returns
    -------
    list of TransferOutcome, in the source's key order.
    """
    pending = compute_all_shape_keys(
        source, target, key_filter=key_filter, progress=progress, **options
    )
    return write_shape_keys(pending)


# -- the ratio slider and in-betweens ------------------------------------------------------------


def transferred_keys(target: bpy.types.Object) -> list[str]:
    """Names of the target's keys made by Stretch Transfer (those with a Ratio slider)."""
    keys = target.data.shape_keys
    present = set() if keys is None else set(keys.key_blocks.keys())
    return [record.name for record in target.stretch_transfer_keys if record.name in present]


@dataclass
class RatioSolve:
    """A Ratio-slider solve, read from Blender and ready to run.

    :meth:`run` touches no Blender data (NumPy and SciPy only), so the interactive slider runs
    it in a worker thread while the UI stays responsive; :func:`write_ratio` then writes the
    result back on the main thread. :func:`set_ratio` does all three in one go.
    """

    target_name: str
    key_name: str
    pair: _Pair
    recipe: KeyRecipe
    deformed_world: np.ndarray
    initial: np.ndarray
    warnings: list[str]
    previous: TransferResult | None = None
    preview: bool = False  # a slider drag's quick solve (``solver_bridge.DRAG_PREVIEW``)

    def run(self) -> TransferResult:
        return _solve(
            self.pair,
            self.recipe,
            self.deformed_world,
            initial=self.initial,
            key_name=self.key_name,
            previous=self.previous,
            preview=self.preview,
        )


def plan_ratio(
    target: bpy.types.Object, key_name: str, ratio: float, preview: bool = False
) -> RatioSolve:
    """Read everything a re-solve of ``key_name`` at ``ratio`` needs (checks included).

    ``preview`` plans the quick solve a slider drag makes: to tolerance 1e-3, without the
    inversion repair (the worker solves the last move again at the key's quality).
    """
    ratio = solver_bridge.check_ratio(ratio)
    record, key = _transferred_key(target, key_name)
    recipe = dataclasses.replace(transfer_records.load_recipe(record), ratio=ratio)
    pair = _prepare_pair(recipe.source, target, recipe)
    deformed_world, warnings = _read_deformed(pair, recipe, None)
    stored = mesh_arrays.local_to_world(mesh_arrays.key_block_positions(key), pair.target_matrix)
    initial, previous = solver_bridge.recall_answer(pair.target_name, key.name, stored)
    return RatioSolve(
        target.name_full,
        key.name,
        pair,
        recipe,
        deformed_world,
        initial,
        warnings,
        previous,
        preview,
    )


def write_ratio(solve: RatioSolve, result: TransferResult) -> TransferOutcome:
    """Write a finished :class:`RatioSolve` (looked up again by name: it may have run late)."""
    target = bpy.data.objects.get(solve.target_name)
    if target is None:
        raise StretchTransferError(f"The target '{solve.target_name}' is gone")
    _, key = _transferred_key(target, solve.key_name)
    pending = PendingShapeKey(
        target=target,
        name=key.name,
        replace=True,
        local_positions=_to_local(solve.pair, result),
        info=result.info,
        recipe=solve.recipe,
        settings=KeySettings(),
        warnings=solve.warnings + list(result.info.warnings),
        move_slider=False,  # the artist may have dragged on while this solved
    )
    return write_shape_keys([pending])[0]


def set_ratio(target: bpy.types.Object, key_name: str, ratio: float) -> TransferOutcome:
    """Re-solve a transferred key at ``ratio``, starting from its current shape, and rewrite it.

    This is what the Ratio slider does: the method's own (nonlinear) interpolation between
    the target (0), the full transfer (1) and exaggerations, unlike the key's linear value.
    The cached solver setup of the pair is reused, so only the solve itself is paid for.
    """
    solve = plan_ratio(target, key_name, ratio)
    outcome = write_ratio(solve, solve.run())
    with transfer_records.quiet_ratio_updates():
        transfer_records.find_record(target, outcome.key.name).ratio = solve.recipe.ratio
    return outcome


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
    if not (isinstance(count, int) and 1 <= count <= 9):
        raise StretchTransferError(f"count: expected a whole number from 1 to 9, got {count!r}")
    record, key = _transferred_key(target, key_name)
    recipe = transfer_records.load_recipe(record)
    pair = _prepare_pair(recipe.source, target, recipe)
    deformed_world, _ = _read_deformed(pair, recipe, None)
    rest = mesh_arrays.local_rest_positions(target).astype(np.float64)
    full = mesh_arrays.key_block_positions(key).astype(np.float64)
    spacing = 1.0 / (count + 1)
    values = _inbetween_values(key, spacing, recipe.ratio)
    solved: dict[float, np.ndarray] = {1.0: mesh_arrays.local_to_world(full, pair.target_matrix)}
    corrections: dict[float, np.ndarray] = {}
    for done, value in enumerate(sorted(values, key=lambda v: abs(v - 1.0))):
        if progress is not None:
            progress(done, len(values), f"in-between {value:.2f} of '{key.name}'")
        nearest = min(solved, key=lambda v: abs(v - value))
        step_recipe = dataclasses.replace(recipe, ratio=value * recipe.ratio)
        result = _solve(
            pair, step_recipe, deformed_world, initial=solved[nearest], key_name=key.name
        )
        solved[value] = result.positions
        # Stored relative to the Basis: the solved shape minus the main key's linear share.
        corrections[value] = _to_local(pair, result) - value * (full - rest)
    for name in [item.name for item in record.inbetweens]:
        old = target.data.shape_keys.key_blocks.get(name)
        if old is not None:
            shape_key_writer.remove_shape_key(target, old)
    record.inbetweens.clear()
    baked = []
    for value in sorted(corrections):
        inbetween, _ = shape_key_writer.write_shape_key(
            target, f"{key.name} in-between {value:.2f}", corrections[value], replace=False
        )
        shape_key_writer.apply_key_settings(
            inbetween,
            KeySettings(
                value=0.0,
                slider_min=0.0,
                slider_max=1.0,
                mute=key.mute,
                vertex_group=key.vertex_group,
            ),
        )
        key_drivers.add_hat_driver(inbetween, key, center=value, half_width=spacing)
        item = record.inbetweens.add()
        item.name, item.value = inbetween.name, value
        baked.append(inbetween)
    record.inbetween_ratio = recipe.ratio
    shape_key_writer.tag_changed(target)
    return baked


def _inbetween_values(key: bpy.types.ShapeKey, spacing: float, ratio: float) -> list[float]:
    """Key values to bake: multiples of ``spacing`` in the slider range, but not 0 or 1."""
    first = math.ceil(key.slider_min / spacing - 1e-6)
    last = math.floor(key.slider_max / spacing + 1e-6)
    values = [step * spacing for step in range(first, last + 1)]
    return [
        value
        for value in values
        if abs(value) > 1e-9
        and abs(value - 1.0) > 1e-9
        and abs(value * ratio) <= solver_bridge.RATIO_LIMIT
    ]


def clear_cache() -> None:
    """Forget the cached solver setups (they are rebuilt on demand)."""
    solver_bridge.clear_cache()


# -- pieces -------------------------------------------------------------------------------------


def _complete(options: dict) -> dict:
    """``options`` with every default filled in; an unknown keyword is a ``TypeError``."""
    unknown = sorted(set(options) - set(DEFAULT_OPTIONS))
    if unknown:
        raise TypeError(
            f"unexpected option {', '.join(map(repr, unknown))}; "
            f"the options are {', '.join(DEFAULT_OPTIONS)}"
        )
    return {**DEFAULT_OPTIONS, **options}


def _recipe(
    source: bpy.types.Object,
    deformed: Deformed,
    options: dict,
    depsgraph: bpy.types.Depsgraph | None,
) -> KeyRecipe:
    """Check the options and what ``deformed`` means; an evaluated source is read now."""
    require(mesh_checks.object_problem(source, "source"))
    recipe = KeyRecipe(
        source=source,
        deformed_mode="EVALUATED",
        ratio=solver_bridge.check_ratio(options["ratio"]),
        method=solver_bridge.check_method(options["method"]),
        options=SolverOptions(
            bending=bool(options["bending"]),
            internal=bool(options["internal"]),
            quality=options["quality"],
            keep_static=bool(options["keep_static"]),
        ),
        pin_group=options["pin_group"] or "",
        accept_unconverged=bool(options["accept_unconverged"]),
    )
    if isinstance(deformed, str):
        recipe.deformed_mode, recipe.deformed_key = "SHAPE_KEY", deformed
    elif isinstance(deformed, bpy.types.Object):
        recipe.deformed_mode, recipe.deformed_object = "OBJECT", deformed
    elif deformed is None:
        depsgraph = depsgraph or mesh_arrays.current_depsgraph()
        recipe.frame = bpy.context.scene.frame_current
        recipe.snapshot = mesh_arrays.evaluated_positions_world(source, depsgraph)
    else:
        raise StretchTransferError(
            "deformed: expected a mesh object, the name of one of the source's shape keys, "
            f"or None (the source as evaluated now), got {type(deformed).__name__}"
        )
    return recipe


def _prepare_pair(source: bpy.types.Object, target, recipe: KeyRecipe) -> _Pair:
    """Check that ``source`` and ``target`` match; read their rest shapes; get the setup."""
    require(mesh_checks.object_problem(source, "source"))
    require(mesh_checks.object_problem(target, "target"))
    if target == source:
        raise StretchTransferError(f"The source and the target are the same object '{source.name}'")
    require(mesh_checks.vertex_count_problem(source, target, "target"))
    require(mesh_checks.transform_problem(source, "source"))
    require(mesh_checks.transform_problem(target, "target"))
    polygons = mesh_arrays.polygon_arrays(source.data)
    require(
        mesh_checks.connectivity_problem(
            polygons, mesh_arrays.polygon_arrays(target.data), source, target, "target"
        )
    )
    pins = None
    if recipe.pin_group:
        _check_group(target, recipe.pin_group, "pin group")
        weights = mesh_arrays.vertex_group_weights(target, recipe.pin_group)
        pins = weights if weights.any() else None
    source_rest = mesh_arrays.rest_positions_world(source)
    transfer = solver_bridge.pair_transfer(
        source_rest,
        mesh_arrays.rest_positions_world(target),
        polygons,
        recipe.options,
        pair_name=f"from '{source.name}' onto '{target.name}'",
    )
    matrix = mesh_arrays.world_matrix(target)
    return _Pair(source, target, transfer, source_rest, matrix, pins, target.name)


def _read_deformed(
    pair: _Pair, recipe: KeyRecipe, depsgraph: bpy.types.Depsgraph | None
) -> tuple[np.ndarray, list[str]]:
    """The deformed source in world space, checked against the source; and any warnings."""
    source, n = pair.source, pair.n_vertices
    warnings: list[str] = []
    if recipe.deformed_mode == "SHAPE_KEY":
        keys = source.data.shape_keys
        if keys is None or recipe.deformed_key not in keys.key_blocks:
            raise StretchTransferError(
                f"The source '{source.name}' has no shape key '{recipe.deformed_key}'"
            )
        return mesh_arrays.shape_key_positions_world(source, recipe.deformed_key), warnings
    if recipe.deformed_mode == "EVALUATED":
        positions = recipe.snapshot
        if len(positions) != n:
            raise StretchTransferError(
                f"The source '{source.name}' has {len(positions)} vertices as evaluated and "
                f"{n} in its mesh: a modifier adds or removes vertices (turn it off for the "
                "transfer)"
            )
        return positions, warnings
    deformed = recipe.deformed_object
    require(mesh_checks.object_problem(deformed, "deformed source"))
    require(mesh_checks.vertex_count_problem(source, deformed, "deformed source"))
    require(
        mesh_checks.connectivity_problem(
            mesh_arrays.polygon_arrays(source.data),
            mesh_arrays.polygon_arrays(deformed.data),
            source,
            deformed,
            "deformed source",
        )
    )
    positions = mesh_arrays.evaluated_positions_world(
        deformed, depsgraph or mesh_arrays.current_depsgraph()
    )
    if len(positions) != n:
        raise StretchTransferError(
            f"The deformed source '{deformed.name}' has {len(positions)} vertices after its "
            f"modifiers and the source {n}: turn off modifiers that add or remove vertices"
        )
    if _stands_apart(pair.source_rest, positions):
        warnings.append(
            f"the deformed source '{deformed.name}' stands apart from the source '{source.name}': "
            "its placement is transferred too (objects are compared in world space)"
        )
    return positions, warnings


def _stands_apart(rest: np.ndarray, deformed: np.ndarray) -> bool:
    """Is the deformed mesh moved off the source by more than the source's own size?"""
    size = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0)))
    return float(np.linalg.norm(deformed.mean(axis=0) - rest.mean(axis=0))) > size


def _solve(
    pair: _Pair,
    recipe: KeyRecipe,
    deformed_world: np.ndarray,
    *,
    initial: np.ndarray | None,
    key_name: str,
    previous: TransferResult | None = None,
    preview: bool = False,
) -> TransferResult:
    what = f"key '{key_name}' on '{pair.target_name}'"
    result = solver_bridge.solve(
        pair.transfer,
        deformed_world,
        ratio=recipe.ratio,
        method=recipe.method,
        pinned=pair.pins,
        initial=initial,
        what=what,
        previous=previous,
        preview=preview,
    )
    info = result.info
    if not info.converged and not recipe.accept_unconverged:
        raise NotConvergedError(
            f"The solve of {what} did not converge: relative residual "
            f"{info.relative_residual:.1e} after {info.iterations} iterations (tolerance "
            f"{info.tolerance:.0e}). Nothing was written; try the 'precise' quality, or allow "
            "unconverged results",
            info,
            pair.target_name,
            key_name,
        )
    solver_bridge.remember_answer(pair.target_name, key_name, result)
    return result


def _to_local(pair: _Pair, result: TransferResult) -> np.ndarray:
    local = mesh_arrays.world_to_local(result.positions, pair.target_matrix).astype(np.float32)
    if not np.isfinite(local).all():  # never write NaN or inf into a mesh
        raise StretchTransferError(
            f"The result for '{pair.target_name}' does not fit in the target's local space "
            "(a huge or degenerate transform); nothing was written"
        )
    return local


def _default_name(recipe: KeyRecipe) -> str:
    if recipe.deformed_mode == "SHAPE_KEY":
        return recipe.deformed_key
    if recipe.deformed_mode == "OBJECT":
        return recipe.deformed_object.name
    return f"{recipe.source.name} frame {recipe.frame}"


def _slider_settings(
    target: bpy.types.Object, name: str, replace: bool, ratio: float
) -> KeySettings:
    """Slider range for a written key: up to 2 when exaggerating; a replaced key keeps more."""
    needed = 2.0 if ratio > 1.0 else 1.0
    keys = target.data.shape_keys
    existing = keys.key_blocks.get(name) if (replace and keys is not None) else None
    if existing is not None:
        return KeySettings(slider_max=max(existing.slider_max, needed))
    return KeySettings(slider_min=0.0, slider_max=needed)


def _check_group(target: bpy.types.Object, group: str | None, role: str) -> None:
    if group and group not in target.vertex_groups:
        raise StretchTransferError(
            f"The target '{target.name}' has no vertex group '{group}' (given as {role})"
        )


def _source_keys(source: bpy.types.Object, key_filter: KeyFilter) -> list[bpy.types.ShapeKey]:
    """The source's non-basis keys that pass ``key_filter``; raises if there are none."""
    keys = source.data.shape_keys
    blocks = [] if keys is None else [k for k in keys.key_blocks if k != keys.reference_key]
    if not blocks:
        raise StretchTransferError(f"The source '{source.name}' has no shape keys to transfer")
    if key_filter is None:
        return blocks
    if isinstance(key_filter, str):
        pattern = key_filter.lower()
        chosen = [k for k in blocks if fnmatch.fnmatchcase(k.name.lower(), pattern)]
        what = f"the pattern '{key_filter}'"
    elif callable(key_filter):
        chosen = [k for k in blocks if key_filter(k.name)]
        what = "the filter"
    else:
        wanted = set(key_filter)
        missing = sorted(wanted - {k.name for k in blocks})
        if missing:
            raise StretchTransferError(
                f"The source '{source.name}' has no shape key {', '.join(map(repr, missing))}"
            )
        chosen = [k for k in blocks if k.name in wanted]
        what = "the list"
    if not chosen:
        raise StretchTransferError(f"No shape key of '{source.name}' matches {what}")
    return chosen


def _transferred_key(target, key_name: str):
    """The record and key block of a key made by Stretch Transfer, or an error saying why not."""
    require(mesh_checks.object_problem(target, "target"))
    keys = target.data.shape_keys
    key = None if keys is None else keys.key_blocks.get(key_name)
    if key is None:
        raise StretchTransferError(f"'{target.name}' has no shape key '{key_name}'")
    record = transfer_records.find_record(target, key_name)
    if record is None:
        raise StretchTransferError(
            f"Key '{key_name}' on '{target.name}' was not made by Stretch Transfer"
        )
    return record, key


# -- animation (issue 4: operators/animation_transfer.py does the frame loop) ---------------------

__all__ += [
    "AnimationOutcome",
    "PendingAnimation",
    "compute_animation",
    "matching_shape_keys",
    "transfer_animation",
    "write_animation",
]
AnimationOutcome = animation_transfer.AnimationOutcome
PendingAnimation = animation_transfer.PendingAnimation


def matching_shape_keys(source: bpy.types.Object, key_filter: KeyFilter = None) -> list[str]:
    """Names of the source's keys that :func:`transfer_all_shape_keys` would transfer.

    Raises :class:`StretchTransferError` as it would: no keys, a listed key missing, a pattern
    or filter that matches nothing.
    """
    require(mesh_checks.object_problem(source, "source"))
    return [key.name for key in _source_keys(source, key_filter)]


def compute_animation(
    source: bpy.types.Object,
    target: bpy.types.Object,
    frames: range | Sequence[int],
    *,
    cache_path: str | None = None,
    as_shape_keys: bool = False,
    key_prefix: str | None = None,
    progress: Progress | None = None,
    **options: Unpack[TransferOptions],
) -> PendingAnimation:
    """Solve the animation as :func:`transfer_animation` does (same parameters), showing nothing.

    A point cache is streamed into a hidden temporary file beside ``cache_path``; call
    :func:`write_animation` to move it into place, or ``pending.discard()`` to drop it.
    """
    options = _complete(options)
    frame_range = animation_transfer.check_frame_range(frames)
    require(mesh_checks.object_problem(source, "source"))
    if not as_shape_keys and cache_path is None:
        cache_path = animation_transfer.default_cache_path(target)
    scene = bpy.context.scene
    with animation_transfer.frame_restored(scene):
        scene.frame_set(frame_range.start)  # rest shapes are placed as at the first frame
        recipe = _recipe(source, None, options, None)
        pair = _prepare_pair(source, target, recipe)
    _check_group(target, options["mask_group"], "mask group")

    def solve_frame(
        frame: int,
        evaluated: np.ndarray,
        initial: np.ndarray | None,
        previous: TransferResult | None = None,
    ):
        frame_recipe = dataclasses.replace(recipe, frame=frame, snapshot=evaluated)
        deformed_world, _ = _read_deformed(pair, frame_recipe, None)
        name = f"{source.name} frame {frame}"
        result = _solve(
            pair, frame_recipe, deformed_world, initial=initial, key_name=name, previous=previous
        )
        return result, _to_local(pair, result)

    return animation_transfer.solve_frames(
        source,
        target,
        frame_range,
        solve_frame,
        cache_path=None if as_shape_keys else cache_path,
        mask_group=options["mask_group"],
        key_prefix=key_prefix or "",
        replace=options["replace"],
        progress=progress,
    )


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
    **options: Unpack[TransferOptions],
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
    **options
        As in :func:`transfer_shape_key`: ``replace`` (for the per-frame keys), ``ratio``,
        ``method``, ``quality``, ``keep_static``, ``pin_group``, ``mask_group``, ``bending``,
        ``internal``, ``accept_unconverged``.

    Returns
    -------
    AnimationOutcome
        ``reports`` (one :class:`~operators.animation_transfer.FrameReport` per frame),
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
        **options,
    )
    return write_animation(pending)
