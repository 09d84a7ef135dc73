# SPDX-License-Identifier: GPL-3.0-or-later
"""A transferred key solved again from its record: the Ratio slider and Bake In-betweens.

A :class:`RatioSolve` is read from Blender on the main thread (:func:`plan_ratio`); its
:meth:`~RatioSolve.run` touches no Blender data, so the interactive slider runs it in a worker
thread (``ratio_slider_worker``); :func:`write_ratio` writes the result back on the main
thread. :func:`set_ratio` does all three at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ..solver import TransferResult
from . import (
    key_drivers,
    key_records,
    mesh_arrays,
    pairs,
    shape_key_writer,
    solver_bridge,
)
from .errors import BadOptionError, MissingInputError, StretchTransferError
from .key_records import KeyRecipe
from .options import RATIO_LIMIT, check_ratio
from .shape_key_transfer import PendingShapeKey, Progress, TransferOutcome, write_shape_keys
from .shape_key_writer import KeySettings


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
    pair: pairs.Pair
    recipe: KeyRecipe
    deformed_world: np.ndarray
    initial: np.ndarray
    warnings: list[str]
    previous: TransferResult | None = None
    preview: bool = False  # a slider drag's quick solve (``solver_bridge.DRAG_PREVIEW``)

    def run(self) -> TransferResult:
        return pairs.solve(
            self.pair,
            self.recipe,
            self.deformed_world,
            initial=self.initial,
            key_name=self.key_name,
            previous=self.previous,
            preview=self.preview,
        )


def plan_ratio(
    target: bpy.types.Object,
    key_name: str,
    ratio: float,
    preview: bool = False,
    reuse: RatioSolve | None = None,
) -> RatioSolve:
    """Read everything a re-solve of ``key_name`` at ``ratio`` needs (checks included).

    ``reuse``, an earlier plan of the same key (the previous move of a drag), lends its checked
    pair and deformed source: the meshes are not read, checked and hashed again, only the key's
    current shape is (where the solve starts). A plan of a key whose vertex count changed since
    is not reused.
    """
    ratio = check_ratio(ratio)
    record, key = transferred_key(target, key_name)
    if (
        reuse is not None
        and reuse.target_name == target.name_full
        and reuse.key_name == key.name
        and len(key.points) == reuse.pair.n_vertices
    ):
        pair, recipe = reuse.pair, reuse.recipe.at_ratio(ratio)
        deformed_world, warnings = reuse.deformed_world, reuse.warnings
    else:
        recipe = key_records.load_recipe(record).at_ratio(ratio)
        pair = pairs.prepare_pair(recipe.source, target, recipe)
        deformed_world, warnings = pairs.read_deformed(pair, recipe, None)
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
        raise MissingInputError(f"The target '{solve.target_name}' is gone")
    _, key = transferred_key(target, solve.key_name)
    pending = PendingShapeKey(
        target=target,
        name=key.name,
        replace=True,
        local_positions=pairs.to_local(solve.pair, result),
        info=result.info,
        recipe=solve.recipe,
        settings=KeySettings(),
        warnings=solve.warnings + list(result.info.warnings),
        move_slider=False,  # the artist may have dragged on while this solved
        target_state=solve.pair.target_state,
        binding=solve.pair.binding_to_keep(),
    )
    return write_shape_keys([pending])[0]


def set_ratio(target: bpy.types.Object, key_name: str, ratio: float) -> TransferOutcome:
    """Re-solve a transferred key at ``ratio``, starting from its current shape, and rewrite it."""
    solve = plan_ratio(target, key_name, ratio)
    outcome = write_ratio(solve, solve.run())
    with key_records.quiet_ratio_updates():
        key_records.find_record(target, outcome.key.name).ratio = solve.recipe.ratio
    return outcome


def resolve_from_record(target: bpy.types.Object, key_name: str) -> None:
    """Re-solve a key at its record's ratio now; a failure goes into the record's status."""
    record = key_records.find_record(target, key_name)
    if record is None:
        return
    try:
        set_ratio(target, key_name, record.ratio)
    except StretchTransferError as error:
        record.status = str(error)


def bake_inbetweens(
    target: bpy.types.Object, key_name: str, count: int = 3, progress: Progress | None = None
) -> list[bpy.types.ShapeKey]:
    """Store the key's nonlinear path as in-between keys driven by the key's own value."""
    if not (isinstance(count, int) and 1 <= count <= 9):
        raise BadOptionError(f"count: expected a whole number from 1 to 9, got {count!r}")
    record, key = transferred_key(target, key_name)
    recipe = key_records.load_recipe(record)
    pair = pairs.prepare_pair(recipe.source, target, recipe)
    deformed_world, _ = pairs.read_deformed(pair, recipe, None)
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
        step_recipe = recipe.at_ratio(value * recipe.ratio)
        result = pairs.solve(
            pair, step_recipe, deformed_world, initial=solved[nearest], key_name=key.name
        )
        solved[value] = result.positions
        # Stored relative to the Basis: the solved shape minus the main key's linear share.
        corrections[value] = pairs.to_local(pair, result) - value * (full - rest)
    for name in [item.name for item in record.inbetweens]:
        old = target.data.shape_keys.key_blocks.get(name)
        if old is not None:
            shape_key_writer.remove_shape_key(target, old)
    record.inbetweens.clear()
    baked = []
    for value in sorted(corrections):
        name = shape_key_writer.key_name(f"{key.name} in-between {value:.2f}")
        inbetween, _ = shape_key_writer.write_shape_key(
            target, name, corrections[value], replace=False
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
        if abs(value) > 1e-9 and abs(value - 1.0) > 1e-9 and abs(value * ratio) <= RATIO_LIMIT
    ]


def transferred_key(target, key_name: str):
    """The record and key block of a key made by Stretch Transfer, or an error saying why not."""
    pairs.require_mesh(target, "target")
    keys = target.data.shape_keys
    key_name = shape_key_writer.key_name(key_name)
    key = None if keys is None else keys.key_blocks.get(key_name)
    if key is None:
        raise MissingInputError(f"'{target.name}' has no shape key '{key_name}'")
    record = key_records.find_record(target, key_name)
    if record is None:
        raise MissingInputError(
            f"Key '{key_name}' on '{target.name}' was not made by Stretch Transfer"
        )
    return record, key
