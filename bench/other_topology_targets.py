# SPDX-License-Identifier: GPL-3.0-or-later
"""Targets of another topology: ours beside Blender's Surface Deform route, full and coarse.

    python bench/other_topology_targets.py [--vertices 800] [--out FILE]

Needs the ``bpy`` module (``make venv``): Blender makes the coarse targets and runs the
Surface Deform route. For each proxy of ``makehuman_difftopo_dev.npz`` (MakeHuman's base mesh
as the source, the proxy fitted to another body as the target), and for the same proxy
decimated to about ``--vertices`` vertices (Blender's Decimate, collapse), every case is
transferred three ways:

- **ours**: ``Transfer(S, T, source_polygons, target_faces=target_polygons)``, the product's
  path (the target's vertices bound from geometry, the stretch transfer on its own mesh);
- **Surface Deform after Shrinkwrap**: what a Blender user does today. The source gets a
  Shrinkwrap onto the target (projected along its normals, both ways); its result, with each
  key's offsets added, is a fitted source with the same keys; the target is bound to it with
  Surface Deform and each key is read off the target's evaluated mesh (the fitted source
  triangulated: Surface Deform refuses to bind to the concave quads a Shrinkwrap leaves);
- **Surface Deform on our fit**: the same bind, on the source as our registration fits it
  (``surface_correspondence.fit_onto``): the same correspondence as ours, Blender's transfer;
- **ours with landmarks**: ours, given ``--landmarks`` point landmarks per expression where it
  moves most (farthest apart among the target vertices that move at least half as much as the
  most), each paired with the source vertex the data's stored binding weighs most (for a
  coarse vertex, that of the proxy vertex nearest its point on the proxy): markers an artist
  would set on the lids, lips and brows. The stored binding serves only to place them.

A coarse target's references are the proxy's references read at the coarse vertices: each is
bound to its closest point of the full proxy at rest (barycentric weights, plus its offset
turned with the triangle), and read on the proxy's reference. rel is the brief's, poses after a
rigid fit. Writes ``bench/results/other_topology_targets.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cases  # noqa: F401  (puts the repository root on sys.path, for solver)
import numpy as np

from solver import Polygons, Transfer
from solver.mesh_topology import polygon_mesh
from solver.rigid_alignment import fit_rigid
from solver.surface_correspondence import closest_points, fit_onto

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "makehuman"
RESULTS = Path(__file__).resolve().parent / "results" / "other_topology_targets.md"
ROUTES = ("ours", "Surface Deform after Shrinkwrap", "Surface Deform on our fit")
MARKED = "ours with landmarks"


def rel(result: np.ndarray, reference: np.ndarray, rest: np.ndarray, expression: bool) -> float:
    if not expression:
        result = fit_rigid(result, reference).apply(result)
    motion = np.sqrt(np.mean(np.sum((reference - rest) ** 2, 1)))
    return float(np.sqrt(np.mean(np.sum((result - reference) ** 2, 1))) / motion)


def polygons_of(sizes: np.ndarray, indices: np.ndarray) -> list[list[int]]:
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    return [indices[s : s + k].tolist() for s, k in zip(starts, sizes, strict=True)]


def polygons_object(polygons: list[list[int]]) -> Polygons:
    """The solver's :class:`Polygons` of a list of polygons (as Blender's meshes give them)."""
    sizes = np.array([len(p) for p in polygons])
    return Polygons(sizes, np.concatenate(polygons).astype(np.int64))


def proxy_meshes(data, group: str, blender: Blender, vertices: int) -> tuple:
    """One proxy of makehuman_difftopo_dev and the same decimated by Blender to about
    ``vertices``: the proxy's positions, polygons, triangles and references, and the coarse
    target's positions and polygons."""
    proxy = data[f"{group}_T"].astype(np.float64)
    polygons = polygons_of(data[f"{group}_poly_sizes"], data[f"{group}_poly_indices"])
    references = data[f"{group}_GT"].astype(np.float64)
    coarse, coarse_polygons = blender.decimate(proxy, polygons, vertices)
    return proxy, polygons, data[f"{group}_faces_tri"], references, coarse, coarse_polygons


class Blender:
    """The scene the Surface Deform route and the decimation run in."""

    def __init__(self) -> None:
        import bpy

        self.bpy = bpy
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)

    def mesh_object(self, name: str, vertices: np.ndarray, polygons: list[list[int]]):
        bpy = self.bpy
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata(vertices.tolist(), [], polygons)
        mesh.update()
        ob = bpy.data.objects.new(name, mesh)
        bpy.context.scene.collection.objects.link(ob)
        return ob

    def evaluated(self, ob, polygons: bool = False):
        """The object's evaluated vertices (and, with ``polygons``, its polygons)."""
        depsgraph = self.bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        ev = ob.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        out = np.empty(3 * len(mesh.vertices), dtype=np.float32)
        mesh.vertices.foreach_get("co", out)
        polys = [list(p.vertices) for p in mesh.polygons] if polygons else None
        ev.to_mesh_clear()
        vertices = out.reshape(-1, 3).astype(np.float64)
        return (vertices, polys) if polygons else vertices

    def remove(self, *obs) -> None:
        for ob in obs:
            mesh = ob.data
            self.bpy.data.objects.remove(ob)
            self.bpy.data.meshes.remove(mesh)

    def decimate(self, vertices: np.ndarray, polygons: list[list[int]], wanted: int):
        """The mesh decimated (collapse) to about ``wanted`` vertices: vertices, polygons."""
        ob = self.mesh_object("Coarse", vertices, polygons)
        modifier = ob.modifiers.new("decimate", "DECIMATE")
        modifier.ratio = wanted / len(vertices)
        coarse, polys = self.evaluated(ob, polygons=True)
        self.remove(ob)
        return coarse, polys

    def shrinkwrapped(self, source, source_polys, target, target_polys) -> np.ndarray:
        s = self.mesh_object("Source", source, source_polys)
        t = self.mesh_object("Target", target, target_polys)
        modifier = s.modifiers.new("wrap", "SHRINKWRAP")
        modifier.target = t
        # Along the normals both ways: the nearest surface point piles thousands of vertices
        # onto one another where the bodies differ, and Surface Deform cannot bind to that.
        modifier.wrap_method = "PROJECT"
        modifier.use_negative_direction = True
        modifier.use_positive_direction = True
        fitted = self.evaluated(s)
        self.remove(s, t)
        return fitted

    def surface_deform(self, fitted, offsets, source_polys, target, target_polys) -> list:
        """The target bound with Surface Deform to ``fitted``, read under each key
        ``fitted + offsets[k]``."""
        s = self.mesh_object("Fitted", fitted, source_polys)
        s.shape_key_add(name="Basis")
        for k, offset in enumerate(offsets):
            key = s.shape_key_add(name=f"key{k}", from_mix=False)
            key.points.foreach_set("co", (fitted + offset).astype(np.float32).ravel())
            key.value = 0.0
        t = self.mesh_object("Target", target, target_polys)
        modifier = t.modifiers.new("bind", "SURFACE_DEFORM")
        modifier.target = s
        with self.bpy.context.temp_override(object=t, active_object=t):
            self.bpy.ops.object.surfacedeform_bind(modifier="bind")
        if not modifier.is_bound:
            raise RuntimeError("Surface Deform did not bind")
        out = []
        blocks = s.data.shape_keys.key_blocks
        for k in range(len(offsets)):
            for j in range(len(offsets)):
                blocks[f"key{j}"].value = 1.0 if j == k else 0.0
            out.append(self.evaluated(t))
        self.remove(s, t)
        return out


def stored_source_vertices(data, group: str) -> np.ndarray:
    """(n,) for each proxy vertex, the source vertex the data's stored binding weighs most."""
    heaviest = np.argmax(data[f"{group}_weights"], axis=1)
    return data[f"{group}_ref_vIdxs"][np.arange(len(heaviest)), heaviest]


def landmarks(rest, shapes, kinds: list[bool], per_expression: int, source_vertex) -> list:
    """Point landmarks where the expressions move the target (``rest``, its reference
    ``shapes``) most (module docstring), each paired with its ``source_vertex``."""
    chosen: list[int] = []
    for shape, expression in zip(shapes, kinds, strict=True):
        if not expression:
            continue
        motion = np.linalg.norm(shape - rest, axis=1)
        moving = np.flatnonzero(motion >= 0.5 * motion.max())
        picked = [int(np.argmax(motion))]
        while len(picked) < min(per_expression, len(moving)):
            apart = np.min(
                np.linalg.norm(rest[moving][:, None] - rest[picked][None], axis=2), axis=1
            )
            picked.append(int(moving[np.argmax(apart)]))
        chosen += [p for p in picked if p not in chosen]
    return [(np.array([source_vertex[b]]), np.array([b])) for b in chosen]


def coarse_references(coarse, proxy, proxy_triangles, proxy_shapes) -> list[np.ndarray]:
    """``proxy_shapes`` read at the ``coarse`` vertices: each bound to its closest point of
    the proxy at rest, its offset kept in the triangle's rotation."""
    point, triangle, weights = closest_points(coarse, proxy, proxy_triangles)
    corners = proxy_triangles[triangle]
    offset = coarse - point

    def frames(v):
        e1 = v[corners[:, 1]] - v[corners[:, 0]]
        e2 = v[corners[:, 2]] - v[corners[:, 0]]
        n = np.cross(e1, e2)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        return np.stack([e1, e2, n], axis=2)

    rest_frames = np.linalg.inv(frames(proxy))
    out = []
    for shape in proxy_shapes:
        u, _, vt = np.linalg.svd(frames(shape) @ rest_frames)
        flip = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= flip[:, None]
        base = np.einsum("ij,ijk->ik", weights, shape[corners])
        out.append(base + np.einsum("ijk,ik->ij", u @ vt, offset))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vertices", type=int, default=800, help="the coarse target's size")
    parser.add_argument("--landmarks", type=int, default=4, help="landmarks per expression")
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args()
    data = np.load(DATA / "makehuman_difftopo_dev.npz")
    source = data["S"].astype(np.float64)
    source_polys = polygons_of(data["base_poly_sizes"], data["base_poly_indices"])
    source_polygons = Polygons(data["base_poly_sizes"], data["base_poly_indices"])
    deformed = data["Sd"].astype(np.float64)
    offsets = list(deformed - source)
    kinds = [str(k) != "pose" for k in data["deform_kind"]]
    names = [str(n) for n in data["deform_names"]]
    source_triangles = polygon_mesh(source_polygons, len(source)).triangles
    blender = Blender()
    rows = []
    for group in (str(g) for g in data["group_names"]):
        proxy, proxy_polys, proxy_triangles, references, coarse, coarse_polys = proxy_meshes(
            data, group, blender, args.vertices
        )
        stored = stored_source_vertices(data, group)
        # A coarse vertex's landmark partner: that of the proxy vertex nearest its point.
        _, on, weights = closest_points(coarse, proxy, proxy_triangles)
        nearest = proxy_triangles[on][np.arange(len(coarse)), np.argmax(weights, axis=1)]
        targets = {
            "proxy": (proxy, proxy_polys, list(references), stored),
            "coarse": (
                coarse,
                coarse_polys,
                coarse_references(coarse, proxy, proxy_triangles, references),
                stored[nearest],
            ),
        }
        for size, (target, polys, refs, source_vertex) in targets.items():
            target_polygons = polygons_object(polys)
            started = time.perf_counter()
            ours = Transfer(source, target, source_polygons, target_faces=target_polygons)
            setup = time.perf_counter() - started
            started = time.perf_counter()
            answers = {"ours": [ours.solve(d).positions for d in deformed]}
            solves = (time.perf_counter() - started) / len(deformed)
            wrapped = blender.shrinkwrapped(source, source_polys, target, polys)
            answers[ROUTES[1]] = blender.surface_deform(
                wrapped, offsets, source_triangles.tolist(), target, polys
            )
            target_triangles = polygon_mesh(target_polygons, len(target)).triangles
            our_fit = fit_onto(source, source_triangles, target, target_triangles)
            answers[ROUTES[2]] = blender.surface_deform(
                our_fit, offsets, source_triangles.tolist(), target, polys
            )
            routes = ROUTES
            if args.landmarks:
                marks = landmarks(target, refs, kinds, args.landmarks, source_vertex)
                marked = Transfer(
                    source,
                    target,
                    source_polygons,
                    target_faces=target_polygons,
                    landmarks=marks,
                )
                answers[MARKED] = [marked.solve(d).positions for d in deformed]
                routes = (*ROUTES, MARKED)
            for k, name in enumerate(names):
                figures = [rel(answers[r][k], refs[k], target, kinds[k]) for r in routes]
                rows.append((group, size, len(target), name, kinds[k], figures, setup, solves))
                print(
                    f"{group:16s} {size:6s} {len(target):6d} {name:26s} "
                    + " ".join(f"{f:.3f}" for f in figures),
                    flush=True,
                )
    write(rows, args)


def write(rows: list, args) -> None:
    lines = [
        "Targets of another topology, ours beside Blender's Surface Deform route "
        f"(`bench/other_topology_targets.py --vertices {args.vertices}`). rel: poses after a "
        "rigid fit, expressions raw. The coarse target is the proxy decimated by Blender "
        "(collapse); its references are the proxy's read at its vertices.",
        "",
        "| proxy | target | vertices | case | " + " | ".join((*ROUTES, MARKED)) + " |",
        "|---|---|---|---|" + "---|" * (len(ROUTES) + 1),
    ]

    def cells(figures) -> str:
        padded = [*figures, *[None] * (len(ROUTES) + 1 - len(figures))]
        return " | ".join("" if f is None else f"{f:.3f}" for f in padded)

    for group, size, n, name, _, figures, _, _ in rows:
        lines.append(f"| {group} | {size} | {n} | {name} | {cells(figures)} |")
    lines += ["", "Means:", "", "| target | group | " + " | ".join((*ROUTES, MARKED)) + " |"]
    lines.append("|---|---|" + "---|" * (len(ROUTES) + 1))
    for size in ("proxy", "coarse"):
        for label, expression in (("poses", False), ("expressions", True)):
            chosen = [r for r in rows if r[1] == size and r[4] == expression]
            if not chosen:
                continue
            width = min(len(r[5]) for r in chosen)
            means = [np.mean([r[5][i] for r in chosen]) for i in range(width)]
            lines.append(f"| {size} | {label} | {cells(means)} |")
    lines += ["", "| proxy | target | vertices | ours: setup s | ours: a further key s |"]
    lines.append("|---|---|---|---|---|")
    seen = set()
    for group, size, n, _, _, _, setup, solves in rows:
        if (group, size) not in seen:
            seen.add((group, size))
            lines.append(f"| {group} | {size} | {n} | {setup:.1f} | {solves:.2f} |")
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
