# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender mesh data to NumPy arrays and back: positions, polygons, vertex weights, frames.

Everything is read with ``foreach_get`` into typed float32/int32 buffers (Blender's own storage
types, the fast path) and converted afterwards. Positions come out as (n, 3) float64 in world
space, the one common frame the solver works in; results go back into an object's local space.
"""

from __future__ import annotations

import hashlib

import bpy
import numpy as np


def world_matrix(ob: bpy.types.Object) -> np.ndarray:
    """The object's 4x4 world matrix as float64."""
    return np.array(ob.matrix_world, dtype=np.float64)


def local_to_world(local: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(n, 3) local positions to world positions (float64) by the 4x4 ``matrix``."""
    return np.asarray(local, dtype=np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def world_to_local(world: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(n, 3) world positions into the local space of an object with world ``matrix``."""
    inverse = np.linalg.inv(matrix)
    return np.asarray(world, dtype=np.float64) @ inverse[:3, :3].T + inverse[:3, 3]


def mesh_positions(mesh: bpy.types.Mesh) -> np.ndarray:
    """(n, 3) float32 vertex positions of ``mesh`` (its own coordinates, no shape keys)."""
    buffer = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    position = mesh.attributes.get("position")
    if position is not None and position.data_type == "FLOAT_VECTOR":
        position.data.foreach_get("vector", buffer)
    else:  # older files or builds without the generic attribute
        mesh.vertices.foreach_get("co", buffer)
    return buffer.reshape(-1, 3)


def key_block_positions(key_block: bpy.types.ShapeKey) -> np.ndarray:
    """(n, 3) float32 positions stored in a shape key (the mesh's local space)."""
    buffer = np.empty(len(key_block.points) * 3, dtype=np.float32)
    key_block.points.foreach_get("co", buffer)
    return buffer.reshape(-1, 3)


def set_key_block_positions(key_block: bpy.types.ShapeKey, local: np.ndarray) -> None:
    """Write (n, 3) local positions into a shape key (stored as float32)."""
    buffer = np.ascontiguousarray(local, dtype=np.float32).ravel()
    key_block.points.foreach_set("co", buffer)


def local_rest_positions(ob: bpy.types.Object) -> np.ndarray:
    """(n, 3) float32 rest positions in local space: the reference (Basis) key, else the mesh.

    Shape keys are stored relative to the reference key, so that is the rest shape whenever
    the mesh has keys.
    """
    keys = ob.data.shape_keys
    if keys is not None and keys.reference_key is not None:
        return key_block_positions(keys.reference_key)
    return mesh_positions(ob.data)


def shape_fingerprint(ob: bpy.types.Object) -> bytes:
    """A digest of the object's rest shape as stored (vertex count and rest positions): a key
    solved for one shape must not be written onto another."""
    return hashlib.blake2b(local_rest_positions(ob).tobytes(), digest_size=16).digest()


def rest_positions_world(ob: bpy.types.Object) -> np.ndarray:
    """(n, 3) float64 rest positions of a mesh object in world space."""
    return local_to_world(local_rest_positions(ob), world_matrix(ob))


def shape_key_positions_world(ob: bpy.types.Object, key_name: str) -> np.ndarray:
    """(n, 3) float64 world positions of the shape key ``key_name`` of a mesh object."""
    key_block = ob.data.shape_keys.key_blocks[key_name]
    return local_to_world(key_block_positions(key_block), world_matrix(ob))


def current_depsgraph() -> bpy.types.Depsgraph:
    """The evaluated dependency graph of the current scene and view layer.

    Timers (the interactive Ratio slider) may run with a reduced context; the scene's active
    view layer then still has its depsgraph.
    """
    if bpy.context.view_layer is not None:
        return bpy.context.evaluated_depsgraph_get()
    scene = bpy.context.scene or bpy.data.scenes[0]
    return scene.view_layers[0].depsgraph


def evaluated_positions_world(ob: bpy.types.Object, depsgraph: bpy.types.Depsgraph) -> np.ndarray:
    """(n, 3) float64 world positions of ``ob`` as evaluated now.

    Includes its modifiers, armature pose and shape-key mix at the current frame. The count
    can differ from the mesh's own when a modifier adds or removes vertices; callers check.
    """
    evaluated = ob.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        local = mesh_positions(mesh)
        matrix = np.array(evaluated.matrix_world, dtype=np.float64)
    finally:
        evaluated.to_mesh_clear()
    return local_to_world(local, matrix)


def polygon_arrays(mesh: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(sizes, indices)``: corner count of each polygon and the vertex of every corner.

    These are the flat arrays Blender stores (polygon offsets and the corners' vertices, in
    polygon order), which is what ``solver.Polygons`` takes. Since Blender 4.0 polygons own
    contiguous, ordered runs of corners, so sizes follow from the offsets alone.
    """
    n_polygons, n_corners = len(mesh.polygons), len(mesh.loops)
    starts = np.empty(n_polygons, dtype=np.int32)
    mesh.polygons.foreach_get("loop_start", starts)
    corners = np.empty(n_corners, dtype=np.int32)
    corner_vert = mesh.attributes.get(".corner_vert")
    if (
        corner_vert is not None
        and corner_vert.domain == "CORNER"
        and corner_vert.data_type == "INT"
        and len(corner_vert.data) == n_corners
    ):
        corner_vert.data.foreach_get("value", corners)  # one block copy, not one per corner
    else:  # internal names may change: the public path
        mesh.loops.foreach_get("vertex_index", corners)
    sizes = np.diff(np.append(starts, n_corners)).astype(np.int32)
    if n_polygons and (sizes.min() < 1 or starts[0] != 0):
        # Not contiguous after all: read the sizes and gather each polygon's corners.
        mesh.polygons.foreach_get("loop_total", sizes)
        ranges = [np.arange(s, s + k) for s, k in zip(starts, sizes, strict=True)]
        corners = corners[np.concatenate(ranges)]
    return sizes, corners


def vertex_group_members(ob: bpy.types.Object, group_names: list[str]) -> dict[str, np.ndarray]:
    """The vertices of weight above 0 in each of ``group_names``, read in one pass."""
    index_of = {ob.vertex_groups[name].index: name for name in group_names}
    members: dict[str, list[int]] = {name: [] for name in group_names}
    for vertex in ob.data.vertices:
        for element in vertex.groups:
            name = index_of.get(element.group)
            if name is not None and element.weight > 0:
                members[name].append(vertex.index)
    return {name: np.array(ids, dtype=np.int64) for name, ids in members.items()}


def vertex_group_weights(ob: bpy.types.Object, group_name: str) -> np.ndarray:
    """(n,) float64 weights of the vertex group ``group_name``; 0 where a vertex is not in it."""
    group_index = ob.vertex_groups[group_name].index
    weights = np.zeros(len(ob.data.vertices), dtype=np.float64)
    # Blender has no bulk accessor for deform weights; one pass over the vertices is the
    # cheapest public path.
    for vertex in ob.data.vertices:
        for element in vertex.groups:
            if element.group == group_index:
                weights[vertex.index] = element.weight
                break
    return weights
