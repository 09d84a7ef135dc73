# SPDX-License-Identifier: GPL-3.0-or-later
"""Scenes for the extension's tests, built in real Blender data (no mocks), deterministically.

Suzanne (Blender's own monkey), a subdivided cube and an armature-deformed cylinder; smooth
"re-sculpts" that make a target from a source, and smooth deformations that make shape keys.
Also small helpers to read what a test needs back out of Blender.
"""

from __future__ import annotations

import bmesh
import bpy
import numpy as np

# -- objects ------------------------------------------------------------------------------------


def link(ob: bpy.types.Object) -> bpy.types.Object:
    bpy.context.scene.collection.objects.link(ob)
    return ob


def object_from_bmesh(name: str, bm: bmesh.types.BMesh) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    return link(bpy.data.objects.new(name, mesh))


def suzanne(name: str = "Suzanne") -> bpy.types.Object:
    """Blender's monkey: 507 vertices, 500 faces, several separate parts (eyes)."""
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    return object_from_bmesh(name, bm)


def subdivided_cube(name: str = "Cube", cuts: int = 4) -> bpy.types.Object:
    """A closed cube with ``cuts`` extra grid lines per edge (cuts=4: 152 vertices)."""
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=2.0)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
    return object_from_bmesh(name, bm)


def copy_object(ob: bpy.types.Object, name: str) -> bpy.types.Object:
    """A full copy (own mesh data, no shape keys) of ``ob``."""
    copy = ob.copy()
    copy.data = ob.data.copy()
    copy.name = name
    copy.data.name = name
    if copy.data.shape_keys is not None:
        copy.shape_key_clear()
    copy.animation_data_clear()
    return link(copy)


def armature_cylinder(name: str = "Cylinder") -> tuple[bpy.types.Object, bpy.types.Object]:
    """A capped cylinder along z skinned to a two-bone armature; the upper bone is bent.

    Returns ``(cylinder, armature)``. The cylinder's mesh is straight; only its evaluated
    geometry is bent.
    """
    segments, rings, height, radius = 12, 9, 4.0, 0.5
    angles = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    heights = np.linspace(0.0, height, rings)
    bm = bmesh.new()
    grid = [
        [bm.verts.new((radius * np.cos(a), radius * np.sin(a), z)) for a in angles] for z in heights
    ]
    for r in range(rings - 1):
        for s in range(segments):
            t = (s + 1) % segments
            bm.faces.new((grid[r][s], grid[r][t], grid[r + 1][t], grid[r + 1][s]))
    bm.faces.new(list(reversed(grid[0])))
    bm.faces.new(grid[-1])
    cylinder = object_from_bmesh(name, bm)

    armature_data = bpy.data.armatures.new(f"{name} rig")
    armature = link(bpy.data.objects.new(f"{name} rig", armature_data))
    bpy.context.view_layer.objects.active = armature
    bpy.ops.object.mode_set(mode="EDIT")
    lower = armature_data.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, height / 2)
    upper = armature_data.edit_bones.new("upper")
    upper.head, upper.tail = (0, 0, height / 2), (0, 0, height)
    upper.parent = lower
    upper.use_connect = True
    bpy.ops.object.mode_set(mode="OBJECT")

    z = np.array([v.co.z for v in cylinder.data.vertices])
    upper_weight = np.clip((z - height * 0.35) / (height * 0.3), 0.0, 1.0)
    groups = {"lower": cylinder.vertex_groups.new(name="lower")}
    groups["upper"] = cylinder.vertex_groups.new(name="upper")
    for index, w in enumerate(upper_weight):
        groups["upper"].add([index], float(w), "REPLACE")
        groups["lower"].add([index], float(1.0 - w), "REPLACE")
    modifier = cylinder.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature
    bone = armature.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    bone.rotation_euler = (np.radians(50.0), 0.0, 0.0)
    bpy.context.view_layer.update()
    return cylinder, armature


# -- shapes -------------------------------------------------------------------------------------


def positions(ob: bpy.types.Object) -> np.ndarray:
    """(n, 3) float64 local vertex positions of the mesh."""
    buffer = np.empty(len(ob.data.vertices) * 3, dtype=np.float32)
    ob.data.vertices.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def set_positions(ob: bpy.types.Object, local: np.ndarray) -> None:
    ob.data.vertices.foreach_set("co", np.asarray(local, dtype=np.float32).ravel())
    ob.data.update()


def resculpt(points: np.ndarray, amount: float = 0.15) -> np.ndarray:
    """A smooth, deterministic reshaping (same topology): a wider, taller, lopsided variant."""
    p = np.asarray(points, dtype=np.float64)
    centre = p.mean(axis=0)
    q = p - centre
    scale = 1.0 + amount * np.array([1.0, -0.5, 0.8])
    bulge = amount * np.sin(2.0 * q[:, [2]]) * np.array([[0.3, 0.0, 0.0]])
    return centre + q * scale + bulge


def smooth_deformation(points: np.ndarray, strength: float = 0.3) -> np.ndarray:
    """A smooth local deformation: a region pushed outwards and twisted a little.

    The falloff has compact support, so vertices far from the region do not move at all (as in
    a sculpted expression), which is what "keep unchanged regions exact" acts on.
    """
    p = np.asarray(points, dtype=np.float64)
    centre = p.mean(axis=0)
    extent = np.ptp(p, axis=0).max()
    focus = centre + 0.3 * extent * np.array([1.0, -1.0, 0.3])
    reach = np.sum((p - focus) ** 2, axis=1) / (0.45 * extent) ** 2
    falloff = (np.clip(1.0 - reach, 0.0, 1.0) ** 2)[:, None]
    outward = (p - centre) / np.maximum(np.linalg.norm(p - centre, axis=1, keepdims=True), 1e-9)
    twist = np.cross(np.array([0.0, 0.0, 1.0]), p - centre)
    return p + strength * extent * falloff * (0.4 * outward + 0.3 * twist / extent)


def add_shape_key(
    ob: bpy.types.Object, name: str, local: np.ndarray, value: float = 0.0
) -> bpy.types.ShapeKey:
    """A shape key holding ``local`` positions (a Basis is made first if needed)."""
    if ob.data.shape_keys is None:
        ob.shape_key_add(name="Basis", from_mix=False)
    key = ob.shape_key_add(name=name, from_mix=False)
    key.points.foreach_set("co", np.asarray(local, dtype=np.float32).ravel())
    key.value = value
    ob.data.update()
    return key


def key_positions(ob: bpy.types.Object, name: str) -> np.ndarray:
    """(n, 3) float64 local positions stored in the key ``name``."""
    key = ob.data.shape_keys.key_blocks[name]
    buffer = np.empty(len(key.points) * 3, dtype=np.float32)
    key.points.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def evaluated_positions(ob: bpy.types.Object) -> np.ndarray:
    """(n, 3) float64 local positions of ``ob`` as evaluated now."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = ob.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        buffer = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", buffer)
    finally:
        evaluated.to_mesh_clear()
    return buffer.reshape(-1, 3).astype(np.float64)


def to_world(ob: bpy.types.Object, local: np.ndarray) -> np.ndarray:
    m = np.array(ob.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3]


def to_local(ob: bpy.types.Object, world: np.ndarray) -> np.ndarray:
    m = np.linalg.inv(np.array(ob.matrix_world))
    return world @ m[:3, :3].T + m[:3, 3]


def polygons(ob: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    """(sizes, indices) of the mesh's polygons, read the plain way (for solver references)."""
    sizes = np.array([p.loop_total for p in ob.data.polygons])
    indices = np.array([i for p in ob.data.polygons for i in p.vertices])
    return sizes, indices


def head_pair(
    source_name: str = "Head", target_name: str = "NewHead"
) -> tuple[bpy.types.Object, bpy.types.Object]:
    """Suzanne as the source and a re-sculpted Suzanne as the target (same topology)."""
    source = suzanne(source_name)
    target = copy_object(source, target_name)
    set_positions(target, resculpt(positions(source)))
    return source, target


def smiling_head_pair() -> tuple[bpy.types.Object, bpy.types.Object]:
    """``head_pair()`` with a "Smile" and a "Frown" key on the source."""
    source, target = head_pair()
    rest = positions(source)
    add_shape_key(source, "Smile", smooth_deformation(rest, 0.3))
    add_shape_key(source, "Frown", smooth_deformation(rest, -0.3))
    return source, target


def mesh_object(name: str, vertices: np.ndarray, sizes: np.ndarray, indices: np.ndarray):
    """A mesh object of these vertices and polygons (Blender's flat layout), linked."""
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    faces = [tuple(int(i) for i in indices[s : s + k]) for s, k in zip(starts, sizes, strict=True)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in np.asarray(vertices, dtype=np.float64)], [], faces)
    return link(bpy.data.objects.new(name, mesh))


def rippled_pair() -> tuple[bpy.types.Object, bpy.types.Object]:
    """A round tube with a "Stretch" key (its middle stretched along the axis) and a target
    whose skin ripples: there the transferred gradients are ambiguous and the springs solve
    (bench/procedural_meshes.py, ``rippled_tube_case``)."""
    from procedural_meshes import rippled_tube_case

    case = rippled_tube_case(1500)
    sizes, indices = case.faces.sizes, case.faces.indices
    source = mesh_object("Tube", case.source_rest, sizes, indices)
    target = mesh_object("RippledTube", case.target_rest, sizes, indices)
    add_shape_key(source, "Stretch", case.source_deformed)
    return source, target


def select_only(*objects: bpy.types.Object, active: bpy.types.Object | None = None) -> None:
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    bpy.context.view_layer.objects.active = active if active is not None else objects[0]
