# SPDX-License-Identifier: GPL-3.0-or-later
"""Shape keys transferred in two phases: solve everything (:class:`PendingShapeKey`), then write.

:func:`compute_shape_key` and :func:`compute_all_shape_keys` check their input and solve,
touching no Blender data; :func:`write_shape_keys` writes the keys with their settings,
relative keys, drivers and records. A failure before the write leaves every target as it was.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..solver import TransferInfo
from ..solver.surface_correspondence import Correspondence
from . import (
    kept_bindings,
    key_drivers,
    key_records,
    mesh_checks,
    pairs,
    parallel_solves,
    shape_key_writer,
)
from .errors import MissingInputError, require
from .key_records import KeyRecipe
from .options import TransferOptions
from .shape_key_writer import KeySettings

KeyFilter = str | Iterable[str] | Callable[[str], bool] | None
Progress = parallel_solves.Progress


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
    local_positions: np.ndarray | None  # (n, 3) float32, the target's local space
    info: TransferInfo | None  # None while only planned
    recipe: KeyRecipe
    settings: KeySettings
    value_if_new: float = 1.0
    source_key_name: str | None = None  # the source key it came from (Transfer All)
    relative_to: str | None = None  # the source key it is relative to; None: the Basis
    copy_drivers: bool = False
    warnings: list[str] = field(default_factory=list)
    move_slider: bool = True  # set the record's Ratio slider to the solved ratio
    target_state: bytes = b""  # the target's shape fingerprint when it was solved
    # A target of its own topology: its binding to the source, to keep with it (digest, binding).
    binding: tuple[str, Correspondence] | None = None


# -- computing (nothing is written) ------------------------------------------------------------


@dataclass
class KeyPlan:
    """One key to solve, read from Blender: its solve and what its written key will be."""

    job: parallel_solves.SolveJob
    pending: PendingShapeKey  # filled in once solved (positions, info, warnings)


def plan_shape_key(
    source: bpy.types.Object,
    deformed: pairs.Deformed,
    target: bpy.types.Object,
    options: TransferOptions,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
) -> KeyPlan:
    """Read and check what one key of ``target`` from ``deformed`` needs; nothing is solved."""
    recipe = pairs.make_recipe(source, deformed, options, depsgraph)
    pair = pairs.prepare_pair(source, target, recipe)
    name = shape_key_writer.key_name(default_name(recipe) if name is None else name)
    require(shape_key_writer.name_problem(target, name, options.replace))
    deformed_world, warnings = pairs.read_deformed(pair, recipe, depsgraph)
    settings = _slider_settings(target, name, options.replace, recipe.ratio)
    settings.vertex_group = options.mask_group
    settings.value = value
    pending = PendingShapeKey(
        target=target,
        name=name,
        replace=options.replace,
        local_positions=None,
        info=None,
        recipe=recipe,
        settings=settings,
        warnings=warnings,
        target_state=pair.target_state,
    )
    return KeyPlan(parallel_solves.SolveJob(pair, recipe, deformed_world, name), pending)


def plan_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    options: TransferOptions,
    *,
    key_filter: KeyFilter = None,
) -> list[KeyPlan]:
    """Read and check every key of ``source`` that ``key_filter`` lets through, onto
    ``target``; nothing is solved."""
    pairs.require_mesh(source, "source")
    key_blocks = source_keys(source, key_filter)
    recipe = pairs.make_recipe(source, key_blocks[0].name, options, None)
    pair = pairs.prepare_pair(source, target, recipe)  # one setup serves every key
    mask_group = options.mask_group
    reference = source.data.shape_keys.reference_key
    plans = []
    for key_block in key_blocks:
        require(shape_key_writer.name_problem(target, key_block.name, options.replace))
        key_recipe = dataclasses.replace(recipe, deformed_key=key_block.name)
        deformed_world, warnings = pairs.read_deformed(pair, key_recipe, None)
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
        pending = PendingShapeKey(
            target=target,
            name=key_block.name,
            replace=options.replace,
            local_positions=None,
            info=None,
            recipe=key_recipe,
            settings=settings,
            source_key_name=key_block.name,
            relative_to=None if relative in (None, reference) else relative.name,
            copy_drivers=True,
            warnings=warnings,
            target_state=pair.target_state,
        )
        job = parallel_solves.SolveJob(pair, key_recipe, deformed_world, key_block.name)
        plans.append(KeyPlan(job, pending))
    return plans


def start_solving(
    plans: Sequence[KeyPlan], workers: int | None, processes: bool = False
) -> parallel_solves.RunningSolves | parallel_solves.ProcessSolves:
    """The plans' solves on ``workers`` threads (None: every core the memory allows), or with
    ``processes`` on this process and worker processes."""
    largest = max((plan.job.pair.n_vertices for plan in plans), default=1)
    count = parallel_solves.default_workers(largest, workers)
    jobs = [plan.job for plan in plans]
    if processes and count > 1:
        return parallel_solves.ProcessSolves(jobs, count)
    return parallel_solves.RunningSolves(jobs, count)


def finish(plans: Sequence[KeyPlan], results: Sequence) -> list[PendingShapeKey]:
    """The solved keys, ready to write: each result checked (an unconverged one raises)."""
    out = []
    for plan, result in zip(plans, results, strict=True):
        job = plan.job
        result = pairs.accept(job.pair, job.recipe, result, job.key_name)
        out.append(
            dataclasses.replace(
                plan.pending,
                local_positions=pairs.to_local(job.pair, result),
                info=result.info,
                warnings=plan.pending.warnings + list(result.info.warnings),
                binding=job.pair.binding_to_keep(),
            )
        )
    return out


def solve_plans(
    plans: Sequence[KeyPlan],
    workers: int | None = 1,
    progress: Progress | None = None,
    processes: bool = False,
) -> list[PendingShapeKey]:
    """Solve the plans (on ``workers`` threads, or processes) and return the keys, ready to
    write."""
    if not plans:
        return []
    return finish(plans, start_solving(plans, workers, processes).results(progress))


@dataclass
class TransferPlan:
    """Keys read and checked for one or more targets, not yet solved.

    :meth:`solve` solves them all at once (on worker threads) and returns them ready to write;
    :meth:`start` hands them to the threads and returns at once, for a caller that keeps its
    window responsive meanwhile (the panel's operators).
    """

    keys: list[KeyPlan]

    @property
    def total(self) -> int:
        return len(self.keys)

    def solve(
        self,
        workers: int | None = None,
        progress: Progress | None = None,
        processes: bool = False,
    ) -> list[PendingShapeKey]:
        return solve_plans(self.keys, workers, progress, processes)

    def start(self, workers: int | None = None) -> RunningTransfer:
        return RunningTransfer(self.keys, start_solving(self.keys, workers).start())


@dataclass
class RunningTransfer:
    """A :class:`TransferPlan` being solved: ``done`` of ``total`` so far; :meth:`pending`
    waits for the rest and returns the keys ready to write."""

    keys: list[KeyPlan]
    solves: parallel_solves.RunningSolves

    @property
    def done(self) -> int:
        return self.solves.done

    @property
    def total(self) -> int:
        return self.solves.total

    @property
    def finished(self) -> bool:
        return self.solves.finished

    def cancel(self) -> None:
        self.solves.cancel()

    def pending(self) -> list[PendingShapeKey]:
        return finish(self.keys, self.solves.results())


def compute_shape_key(
    source: bpy.types.Object,
    deformed: pairs.Deformed,
    target: bpy.types.Object,
    options: TransferOptions,
    *,
    name: str | None = None,
    value: float | None = None,
    depsgraph: bpy.types.Depsgraph | None = None,
) -> PendingShapeKey:
    """Solve one key of ``target`` from ``deformed``; nothing is written."""
    plan = plan_shape_key(
        source, deformed, target, options, name=name, value=value, depsgraph=depsgraph
    )
    return solve_plans([plan])[0]


def compute_all_shape_keys(
    source: bpy.types.Object,
    target: bpy.types.Object,
    options: TransferOptions,
    *,
    key_filter: KeyFilter = None,
    progress: Progress | None = None,
    workers: int | None = None,
) -> list[PendingShapeKey]:
    """Solve every key of ``source`` that ``key_filter`` lets through onto ``target``."""
    plans = plan_all_shape_keys(source, target, options, key_filter=key_filter)
    return solve_plans(plans, workers, progress)


def source_keys(source: bpy.types.Object, key_filter: KeyFilter) -> list[bpy.types.ShapeKey]:
    """The source's non-basis keys that pass ``key_filter``; raises if there are none."""
    keys = source.data.shape_keys
    blocks = [] if keys is None else [k for k in keys.key_blocks if k != keys.reference_key]
    if not blocks:
        raise MissingInputError(f"The source '{source.name}' has no shape keys to transfer")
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
            raise MissingInputError(
                f"The source '{source.name}' has no shape key {', '.join(map(repr, missing))}"
            )
        chosen = [k for k in blocks if k.name in wanted]
        what = "the list"
    if not chosen:
        raise MissingInputError(f"No shape key of '{source.name}' matches {what}")
    return chosen


def default_name(recipe: KeyRecipe) -> str:
    """A new key's name: the source key's, the deformed object's, or ``<source> frame <n>``."""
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


# -- writing ------------------------------------------------------------------------------------


def write_shape_keys(pending: Sequence[PendingShapeKey]) -> list[TransferOutcome]:
    """Write computed keys onto their targets, in order; returns one outcome per key.

    Keys belong to meshes: when targets share one mesh, each key name is written once, as the
    first of them was solved; the others' outcomes name that key and say so. A target deleted,
    put in Edit Mode or edited since its keys were solved is refused before anything is written.
    """
    for item in pending:  # all checked before any is written
        require(mesh_checks.changed_problem(item.target, item.target_state, f"key '{item.name}'"))
    first_of: dict[tuple[bpy.types.Mesh, str], int] = {}
    by_target: dict[bpy.types.Object, list[int]] = {}
    for index, item in enumerate(pending):
        if first_of.setdefault((item.target.data, item.name), index) == index:
            by_target.setdefault(item.target, []).append(index)
    outcomes: list[TransferOutcome | None] = [None] * len(pending)
    for target, indices in by_target.items():
        written = _write_target(target, [pending[index] for index in indices])
        for index, outcome in zip(indices, written, strict=True):
            outcomes[index] = outcome
    for index, item in enumerate(pending):
        if outcomes[index] is None:
            first = outcomes[first_of[(item.target.data, item.name)]]
            if item.target == first.target:
                note = f"key '{item.name}' was asked for twice: it was written once"
            else:
                note = (
                    f"'{item.target.name}' shares its mesh with '{first.target.name}': key "
                    f"'{first.key.name}' was written once, as solved for '{first.target.name}'"
                )
            outcomes[index] = TransferOutcome(
                first.key, item.info, item.target, [*item.warnings, note]
            )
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
        key_records.store_recipe(
            target, key.name, item.recipe, "; ".join(item.warnings), item.move_slider
        )
        outcomes.append(TransferOutcome(key, item.info, target, list(item.warnings)))
    binding = next((item.binding for item in items if item.binding is not None), None)
    if binding is not None:
        kept_bindings.keep_binding(target, *binding)
    shape_key_writer.tag_changed(target)
    return outcomes
