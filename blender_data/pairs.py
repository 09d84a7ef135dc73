# SPDX-License-Identifier: GPL-3.0-or-later
"""A source and a target made ready to solve: checked, read in world space, their solver setup.

Every transfer goes through here: :func:`make_recipe` reads what the deformed source is,
:func:`prepare_pair` checks that the source and the target match and reads them (their
cached solver setup is made on first use), :func:`read_deformed` reads the deformed source,
:func:`solve` solves one shape and :func:`to_local` turns the answer into the target's local
space, ready to be written.
Nothing here writes to Blender.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..solver import Transfer, TransferResult
from ..solver.surface_correspondence import Correspondence
from . import kept_bindings, mesh_arrays, mesh_checks, solver_bridge
from .errors import (
    BadOptionError,
    MismatchError,
    MissingInputError,
    NotConvergedError,
    require,
)
from .key_records import KeyRecipe
from .options import TransferOptions

Deformed = bpy.types.Object | str | None

# Vertex groups whose names start so, on the source and on a target of its own topology under
# the same name, are landmarks: the same feature on both (a point, a lid's rim, the lips).
# Deform groups often share names across meshes and are left out by the prefix.
LANDMARK_PREFIX = "Landmark"


@dataclass
class Pair:
    """A checked source/target pair; its solver setup (cached) is made when first needed.

    The setup waits so that a run solving on several workers makes each pair's setup on the
    worker that solves its keys, several at once, not one after another before the solves.
    """

    source: bpy.types.Object
    target: bpy.types.Object
    source_rest: np.ndarray  # world
    target_rest: np.ndarray  # world
    polygons: tuple[np.ndarray, np.ndarray]
    options: TransferOptions
    target_matrix: np.ndarray
    pins: np.ndarray | None
    target_name: str  # for messages from a solve running off the main thread
    target_state: bytes = b""  # mesh_arrays.shape_fingerprint of the target as it was read
    # The target's own polygons and landmarks when its topology is not the source's.
    target_topology: solver_bridge.TargetTopology | None = None
    # The binding a solve of this pair found (a target of its own topology with none kept),
    # for the writer to keep with the target.
    found_correspondence: Correspondence | None = field(default=None, repr=False)
    _transfer: Transfer | None = field(default=None, repr=False)
    _setting_up: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def n_vertices(self) -> int:
        return len(self.source_rest)

    def binding_to_keep(self) -> tuple[str, Correspondence] | None:
        """(digest, correspondence) of a binding found for this pair and not kept yet."""
        topology = self.target_topology
        found = self.found_correspondence
        if found is None and self._transfer is not None:  # solved here, on the pair itself
            found = self._transfer.correspondence
        if topology is None or topology.kept is not None or found is None:
            return None
        return topology.digest, found

    @property
    def pair_name(self) -> str:
        return f"from '{self.source.name}' onto '{self.target_name}'"

    @property
    def transfer(self) -> Transfer:
        """The pair's ``Transfer`` (set up on first use, on whichever thread asks first)."""
        with self._setting_up:
            if self._transfer is None:
                self._transfer = solver_bridge.pair_transfer(
                    self.source_rest,
                    self.target_rest,
                    self.polygons,
                    self.options,
                    pair_name=self.pair_name,
                    target_name=self.target_name,
                    target_topology=self.target_topology,
                )
            return self._transfer


def require_mesh(ob, role: str) -> None:
    """Raise unless ``ob`` can be the ``role`` ("source", "target"...): a mesh object with faces.

    In background mode (``batch.py``, a script) an object in Edit Mode is first taken out of
    it, the mesh as stored: a file saved in Edit Mode opens so, and a headless run has no way to
    leave it. With a window the artist is editing, and the check says to leave it first.
    """
    if bpy.app.background and isinstance(ob, bpy.types.Object) and ob.mode == "EDIT":
        override = {"active_object": ob, "object": ob, "edit_object": ob}
        selected = {"selected_objects": [ob], "selected_editable_objects": [ob]}
        try:
            with bpy.context.temp_override(**override, **selected):
                bpy.ops.object.mode_set(mode="OBJECT")  # leaves every object's Edit Mode
        except RuntimeError:
            pass  # the check below says what is wrong
    require(mesh_checks.object_problem(ob, role))


def make_recipe(
    source: bpy.types.Object,
    deformed: Deformed,
    options: TransferOptions,
    depsgraph: bpy.types.Depsgraph | None,
) -> KeyRecipe:
    """What ``deformed`` means, with the options; an evaluated source is read now."""
    require_mesh(source, "source")
    recipe = KeyRecipe(source=source, deformed_mode="EVALUATED", options=options)
    if isinstance(deformed, str):
        recipe.deformed_mode, recipe.deformed_key = "SHAPE_KEY", deformed
    elif isinstance(deformed, bpy.types.Object):
        recipe.deformed_mode, recipe.deformed_object = "OBJECT", deformed
    elif deformed is None:
        depsgraph = depsgraph or mesh_arrays.current_depsgraph()
        recipe.frame = bpy.context.scene.frame_current
        recipe.snapshot = mesh_arrays.evaluated_positions_world(source, depsgraph)
    else:
        raise BadOptionError(
            "deformed: expected a mesh object, the name of one of the source's shape keys, "
            f"or None (the source as evaluated now), got {type(deformed).__name__}"
        )
    return recipe


def check_pair(
    source: bpy.types.Object,
    target,
    options: TransferOptions,
    deformed: bpy.types.Object | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray] | None]:
    """Can ``target`` receive a transfer from ``source`` with ``options``? Raise if not.

    Every check a transfer makes before it reads the shapes: both are meshes with faces, the
    target one that may be written (not the source, nor sharing a mesh with it or with the
    ``deformed`` object), with the same vertex count and connectivity (unless the options take
    a target of other topology), transforms that can be undone, and the vertex groups the
    options name. Returns the source's polygon arrays (read for the connectivity check, and
    what the solver setup needs), and the target's when its topology is another.
    """
    require_mesh(source, "source")
    require_mesh(target, "target")
    require(mesh_checks.target_problem(source, target, deformed))
    # A target of other topology is refused unless the options take one.
    other = options.other_topology
    count = mesh_checks.vertex_count_problem(source, target, "target")
    require(None if other else count)
    require(mesh_checks.transform_problem(source, "source"))
    require(mesh_checks.transform_problem(target, "target"))
    polygons = mesh_arrays.polygon_arrays(source.data)
    target_polygons = mesh_arrays.polygon_arrays(target.data)
    differs = count or mesh_checks.connectivity_problem(
        polygons, target_polygons, source, target, "target"
    )
    require(None if other else differs)
    check_group(target, options.pin_group, "pin group")
    check_group(target, options.mask_group, "mask group")
    return polygons, (target_polygons if differs else None)


def landmark_names(source: bpy.types.Object, target: bpy.types.Object) -> list[str]:
    """The landmark vertex groups of ``source`` and ``target``: names that start with
    :data:`LANDMARK_PREFIX` and are on both, in order."""
    own = {g.name for g in target.vertex_groups if g.name.startswith(LANDMARK_PREFIX)}
    return sorted(own & {g.name for g in source.vertex_groups})


def read_landmarks(
    source: bpy.types.Object, target: bpy.types.Object
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Each landmark group's vertices on the source and on the target (a :class:`MissingInputError`
    for a group that is empty on either)."""
    names = landmark_names(source, target)
    if not names:
        return ()
    on = {ob: mesh_arrays.vertex_group_members(ob, names) for ob in (source, target)}
    for name in names:
        for ob in (source, target):
            if len(on[ob][name]) == 0:
                raise MissingInputError(
                    f"Landmark group '{name}' has no vertices on '{ob.name}': assign the "
                    "feature's vertices on both meshes, or rename the group"
                )
    return tuple((on[source][name], on[target][name]) for name in names)


def check_deformed_object(source: bpy.types.Object, deformed) -> None:
    """Can the mesh object ``deformed`` be the source deformed? Raise if not."""
    require_mesh(deformed, "deformed source")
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


def prepare_pair(source: bpy.types.Object, target, recipe: KeyRecipe) -> Pair:
    """Check that ``source`` and ``target`` match and read their rest shapes (the setup is
    made when first needed: :attr:`Pair.transfer`)."""
    polygons, target_polygons = check_pair(source, target, recipe.options, recipe.deformed_object)
    pins = None
    pin_group = recipe.options.pin_group
    if pin_group:
        weights = mesh_arrays.vertex_group_weights(target, pin_group)
        pins = weights if weights.any() else None
    source_rest = mesh_arrays.rest_positions_world(source)
    target_rest = mesh_arrays.rest_positions_world(target)
    matrix = mesh_arrays.world_matrix(target)
    state = mesh_arrays.shape_fingerprint(target)
    topology = None
    if target_polygons is not None:
        topology = solver_bridge.TargetTopology(target_polygons, read_landmarks(source, target))
        digest = solver_bridge.binding_digest(source_rest, target_rest, polygons, topology)
        kept = kept_bindings.read_binding(target, digest, len(source_rest))
        topology = dataclasses.replace(topology, kept=kept, digest=digest)
    return Pair(
        source,
        target,
        source_rest,
        target_rest,
        polygons,
        recipe.options,
        matrix,
        pins,
        target.name,
        state,
        topology,
    )


def read_deformed(
    pair: Pair, recipe: KeyRecipe, depsgraph: bpy.types.Depsgraph | None
) -> tuple[np.ndarray, list[str]]:
    """The deformed source in world space, checked against the source; and any warnings."""
    source, n = pair.source, pair.n_vertices
    warnings: list[str] = []
    if recipe.deformed_mode == "SHAPE_KEY":
        keys = source.data.shape_keys
        if keys is None or recipe.deformed_key not in keys.key_blocks:
            require(mesh_checks.deformed_problem(source, recipe.deformed_key))
        return mesh_arrays.shape_key_positions_world(source, recipe.deformed_key), warnings
    if recipe.deformed_mode == "EVALUATED":
        positions = recipe.snapshot
        if len(positions) != n:
            raise MismatchError(
                f"The source '{source.name}' has {len(positions)} vertices as evaluated and "
                f"{n} in its mesh: a modifier adds or removes vertices (turn it off for the "
                "transfer)"
            )
        return positions, warnings
    deformed = recipe.deformed_object
    check_deformed_object(source, deformed)
    positions = mesh_arrays.evaluated_positions_world(
        deformed, depsgraph or mesh_arrays.current_depsgraph()
    )
    if len(positions) != n:
        raise MismatchError(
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


def solve(
    pair: Pair,
    recipe: KeyRecipe,
    deformed_world: np.ndarray,
    *,
    initial: np.ndarray | None,
    key_name: str,
    previous: TransferResult | None = None,
    preview: bool = False,
) -> TransferResult:
    """Solve ``key_name`` of the pair; a solve that did not converge raises, unless accepted."""
    result = solver_bridge.solve(
        pair.transfer,
        deformed_world,
        recipe.options,
        pinned=pair.pins,
        initial=initial,
        target_name=pair.target_name,
        key_name=key_name,
        previous=previous,
        preview=preview,
    )
    return accept(pair, recipe, result, key_name)


def accept(pair: Pair, recipe: KeyRecipe, result: TransferResult, key_name: str) -> TransferResult:
    """``result`` if it converged (or the options accept it unconverged), else raise; it is
    remembered as the key's answer (the Ratio slider starts from it)."""
    info = result.info
    if not info.converged and not recipe.options.accept_unconverged:
        what = f"key '{key_name}' on '{pair.target_name}'"
        raise NotConvergedError(
            f"The solve of {what} did not converge: a vertex would still move "
            f"{info.remaining_move:.0e} of the mesh's size after {info.iterations} iterations "
            f"(the quality stops at {info.tolerance:.0e}). Nothing was written; try the "
            "'precise' quality, or allow unconverged results",
            info,
            pair.target_name,
            key_name,
        )
    solver_bridge.remember_answer(pair.target_name, key_name, result)
    return result


def to_local(pair: Pair, result: TransferResult) -> np.ndarray:
    """The answer in the target's local space, as float32 (what a shape key stores)."""
    local = mesh_arrays.world_to_local(result.positions, pair.target_matrix).astype(np.float32)
    if not np.isfinite(local).all():  # never write NaN or inf into a mesh
        raise MismatchError(
            f"The result for '{pair.target_name}' does not fit in the target's local space "
            "(a huge or degenerate transform); nothing was written"
        )
    return local


def check_group(target: bpy.types.Object, group: str | None, role: str) -> None:
    """Raise unless ``target`` has the vertex group ``group`` (if one is named)."""
    if group and group not in target.vertex_groups:
        raise MissingInputError(
            f"The target '{target.name}' has no vertex group '{group}' (given as {role})"
        )
