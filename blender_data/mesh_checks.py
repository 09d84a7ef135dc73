# SPDX-License-Identifier: GPL-3.0-or-later
"""Plain-language checks that a source, a deformed source and a target can be used together.

Each ``*_problem`` function returns a :class:`~errors.Problem` (a sentence naming what is
wrong, and its error category), or ``None``. Operators' ``poll`` shows the sentence under a
greyed-out button (the cheap checks only); the transfer raises it with :func:`~errors.require`
(all checks, including connectivity).
"""

from __future__ import annotations

import bpy
import numpy as np

from .errors import MismatchError, MissingInputError, Problem, UnsafeTargetError
from .mesh_arrays import shape_fingerprint


def object_problem(ob, role: str) -> Problem | None:
    """Is ``ob`` a usable mesh object for ``role`` ("source", "target", ...)? Cheap."""
    if ob is None:
        return Problem(f"pick a {role}", MissingInputError)
    if not isinstance(ob, bpy.types.Object):
        return Problem(f"the {role} must be a mesh object, got {type(ob).__name__}", MismatchError)
    if ob.type != "MESH":
        return Problem(
            f"the {role} '{ob.name}' is not a mesh (its type is {ob.type.title()})", MismatchError
        )
    if ob.mode == "EDIT":
        return Problem(f"the {role} '{ob.name}' is in Edit Mode: leave it first", UnsafeTargetError)
    if len(ob.data.polygons) == 0:
        return Problem(
            f"the {role} '{ob.name}' has no faces (the transfer needs polygons)", MismatchError
        )
    return None


def target_problem(
    source: bpy.types.Object, target: bpy.types.Object, deformed=None
) -> Problem | None:
    """Can new keys be written on ``target`` without changing anything else? Cheap.

    Shape keys belong to the mesh, not the object: a target that shares its mesh with the
    source (a linked duplicate, Alt+D) would write the source's own keys, and one that shares
    it with the deformed object would change what it is transferred from. Keys written on a
    mesh linked from a library, or on a library override, are not saved with the file.
    """
    if target.override_library is not None or target.data.override_library is not None:
        return Problem(
            f"the target '{target.name}' is a library override: Blender does not save shape "
            "keys added to an override; make it local first (Object > Relations > Make Local)",
            UnsafeTargetError,
        )
    if not (target.is_editable and target.data.is_editable):
        library = target.library or target.data.library
        return Problem(
            f"the target '{target.name}' is linked from the library '{library.filepath}': keys "
            "written on it would not be saved; make it local first (Object > Relations > Make "
            "Local)",
            UnsafeTargetError,
        )
    if target == source:
        return Problem(
            f"the source and the target are the same object '{source.name}'", UnsafeTargetError
        )
    if target.data == source.data:
        return Problem(
            f"the target '{target.name}' shares its mesh with the source '{source.name}' (a "
            "linked duplicate): its keys would be the source's own; give it a mesh of its own "
            "(Object > Relations > Make Single User)",
            UnsafeTargetError,
        )
    if isinstance(deformed, bpy.types.Object) and deformed.data == target.data:
        return Problem(
            f"the target '{target.name}' shares its mesh with the deformed source "
            f"'{deformed.name}': its new key would change the deformed source too",
            UnsafeTargetError,
        )
    return None


def changed_problem(target: bpy.types.Object, fingerprint: bytes, what: str) -> Problem | None:
    """Is ``target`` still the mesh ``what`` ("key 'Smile'") was solved for, ready to write?

    Between a solve and its write the artist may have edited the target (the Ratio slider
    solves in a thread), or a script may have: writing then would fill a key of the wrong size
    or relative to another rest shape.
    """
    try:
        name = target.name
    except ReferenceError:  # the object was deleted
        return Problem(f"the target of {what} is gone", MissingInputError)
    if target.mode == "EDIT":
        return Problem(f"the target '{name}' is in Edit Mode: leave it first", UnsafeTargetError)
    if shape_fingerprint(target) != fingerprint:
        return Problem(
            f"the target '{name}' changed after {what} was solved (its mesh was edited): "
            "nothing was written; transfer it again",
            UnsafeTargetError,
        )
    return None


def transform_problem(ob: bpy.types.Object, role: str) -> Problem | None:
    """Can the object's world transform be undone (no axis scaled to zero)?"""
    matrix = np.array(ob.matrix_world, dtype=np.float64)[:3, :3]
    size = max(float(np.abs(matrix).max()), 1e-30)
    if abs(float(np.linalg.det(matrix))) <= 1e-12 * size**3:
        return Problem(
            f"the {role} '{ob.name}' is scaled to zero along an axis (check its Scale)",
            MismatchError,
        )
    return None


# What a refused target of other topology is told it can do instead.
OTHER_TOPOLOGY_HINT = " (turn on Other Topology to bind it to the source's surface)"


def vertex_count_problem(
    source: bpy.types.Object, other: bpy.types.Object, role: str
) -> Problem | None:
    """Do ``source`` and ``other`` (in ``role``) have the same number of vertices? Cheap."""
    n_source, n_other = len(source.data.vertices), len(other.data.vertices)
    if n_source != n_other:
        hint = OTHER_TOPOLOGY_HINT if role == "target" else ""
        return Problem(
            f"source and {role} have {n_source} and {n_other} vertices{hint}", MismatchError
        )
    return None


def connectivity_problem(
    source_polygons: tuple[np.ndarray, np.ndarray],
    other_polygons: tuple[np.ndarray, np.ndarray],
    source: bpy.types.Object,
    other: bpy.types.Object,
    role: str,
) -> Problem | None:
    """Do two meshes with equal vertex counts join their vertices the same way?

    Equal polygon arrays settle it at once. Otherwise the edge sets are compared, so a mesh
    whose polygons were only reordered (an export round trip) still counts as the same.
    """
    if _same_arrays(source_polygons, other_polygons):
        return None
    if np.array_equal(_edge_set(source.data), _edge_set(other.data)):
        return None
    return Problem(
        f"the {role} '{other.name}' has as many vertices as the source but other "
        f"connectivity ({len(source_polygons[0])} and {len(other_polygons[0])} faces, "
        "joining other vertices)" + (OTHER_TOPOLOGY_HINT if role == "target" else ""),
        MismatchError,
    )


def _same_arrays(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def _edge_set(mesh: bpy.types.Mesh) -> np.ndarray:
    """The mesh's edges as sorted, de-duplicated (min, max) vertex pairs."""
    pairs = np.empty(len(mesh.edges) * 2, dtype=np.int32)
    mesh.edges.foreach_get("vertices", pairs)
    pairs = np.sort(pairs.reshape(-1, 2), axis=1)
    return np.unique(pairs, axis=0)


# -- why a button cannot run (cheap: for an operator's poll) ------------------------------------


def targets_problem(source, targets, deformed=None, other_topology=False) -> Problem | None:
    """Why keys cannot go from ``source`` onto ``targets`` (``deformed``: a deformed object,
    if one is used), with the cheap checks: objects, meshes, vertex counts (unless targets of
    other topology are taken), writable targets."""
    problem = object_problem(source, "source")
    if problem:
        return problem
    if not targets:
        return Problem("pick a target (or make a mesh the active object)", MissingInputError)
    for target in targets:
        problem = (
            object_problem(target, "target")
            or target_problem(source, target, deformed)
            or (None if other_topology else vertex_count_problem(source, target, "target"))
        )
        if problem:
            return problem
    return None


def deformed_problem(source: bpy.types.Object, deformed) -> Problem | None:
    """Why ``deformed`` (a mesh object, one of the source's key names, or None for the source
    as evaluated) cannot be the deformed source, with the cheap checks."""
    if isinstance(deformed, str):
        keys = source.data.shape_keys
        if not deformed:
            return Problem("pick a shape key of the source", MissingInputError)
        if keys is None or deformed not in keys.key_blocks:
            return Problem(
                f"the source '{source.name}' has no shape key '{deformed}'", MissingInputError
            )
        if deformed == keys.reference_key.name:
            return Problem(
                f"'{deformed}' is the source's basis: pick a deformed key", MissingInputError
            )
        return None
    if deformed is None:
        return None
    return object_problem(deformed, "deformed source") or vertex_count_problem(
        source, deformed, "deformed source"
    )


def source_keys_problem(source: bpy.types.Object) -> Problem | None:
    """Why the source has no keys to transfer all of, or None."""
    keys = source.data.shape_keys
    if keys is None or len(keys.key_blocks) < 2:
        return Problem(
            f"the source '{source.name}' has no shape keys to transfer", MissingInputError
        )
    return None
