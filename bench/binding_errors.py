# SPDX-License-Identifier: GPL-3.0-or-later
"""How far our binding of a target of its own topology lies from the data's own.

    python bench/binding_errors.py [--vertices 800]

Needs the ``bpy`` module (Blender decimates the coarse targets). For each proxy of
``makehuman_difftopo_dev.npz`` and for the proxy decimated to about ``--vertices`` vertices,
each target vertex is bound to the source's surface by ``find_correspondence`` (the product's
binding) and by the data's stored binding (a proxy vertex's three base-mesh vertices and
weights; a coarse vertex through its closest point on the proxy), both read on the source at
rest. Prints the distance between the two points (source units, decimetres) over all vertices,
on the vertices each case moves (at least a quarter of its largest motion), and the mean of
the gap by height band: a gap that grows with height is a stretch of the fit along the body,
which the expressions, moving a few vertices of the face, feel most.

With ``--transfer`` it also transfers every case onto each target twice, through our binding
and through the data's (each target vertex's point as above, then its closest point of the
source's surface, given as ``Transfer(..., correspondence=...)``), and prints rel: how much of
a target's error its binding accounts for.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
from other_topology_targets import (
    DATA,
    Blender,
    coarse_references,
    polygons_object,
    proxy_meshes,
    rel,
)

from solver import Polygons, Transfer
from solver.mesh_topology import polygon_mesh
from solver.surface_correspondence import (
    Correspondence,
    SurfaceBinding,
    closest_points,
    find_correspondence,
)


def stored_points(data, group: str, source: np.ndarray, proxy_vertices: np.ndarray, weights):
    """The source points the data's binding gives ``proxy_vertices`` (k, 3) with ``weights``."""
    ids, bound = data[f"{group}_ref_vIdxs"], data[f"{group}_weights"].astype(np.float64)
    points = np.zeros((len(proxy_vertices), 3))
    for k in range(proxy_vertices.shape[1]):
        v = proxy_vertices[:, k]
        points += weights[:, k : k + 1] * np.einsum("vj,vjc->vc", bound[v], source[ids[v]])
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vertices", type=int, default=800)
    parser.add_argument("--transfer", action="store_true", help="rel through both bindings")
    args = parser.parse_args()
    data = np.load(DATA / "makehuman_difftopo_dev.npz")
    source = data["S"].astype(np.float64)
    faces = Polygons(data["base_poly_sizes"], data["base_poly_indices"])
    source_triangles = polygon_mesh(faces, len(source)).triangles
    names = [str(n) for n in data["deform_names"]]
    expression = [str(kind) != "pose" for kind in data["deform_kind"]]
    deformed = data["Sd"].astype(np.float64)
    means: dict[tuple[str, str, bool], list[float]] = {}
    blender = Blender()
    for group in (str(g) for g in data["group_names"]):
        proxy, proxy_polys, proxy_triangles, references, coarse, coarse_polys = proxy_meshes(
            data, group, blender, args.vertices
        )
        coarse_faces = polygons_object(coarse_polys)
        _, on, weights = closest_points(coarse, proxy, proxy_triangles)
        every = np.arange(len(proxy))[:, None]
        targets = {
            "proxy": (proxy, proxy_triangles, list(references),
                      stored_points(data, group, source, every, np.ones((len(proxy), 1)))),
            "coarse": (coarse, polygon_mesh(coarse_faces, len(coarse)).triangles,
                       coarse_references(coarse, proxy, proxy_triangles, references),
                       stored_points(data, group, source, proxy_triangles[on], weights)),
        }  # fmt: skip
        polygons = {"proxy": polygons_object(proxy_polys), "coarse": coarse_faces}
        for size, (target, triangles, shapes, truth) in targets.items():
            found = find_correspondence(source, source_triangles, target, triangles)
            ours = found.binding
            gap = ours.read(source) - truth
            distance = np.linalg.norm(gap, axis=1)
            print(f"{group} {size} ({len(target)} vertices): gap median {np.median(distance):.3f}"
                  f", 90th percentile {np.percentile(distance, 90):.3f}")  # fmt: skip
            height = target[:, 1]
            bands = np.quantile(height, [0.0, 0.3, 0.6, 0.9, 1.0])
            for low, high in itertools.pairwise(bands):
                inside = (height >= low) & (height <= high)
                print(
                    f"   heights {low:6.2f} to {high:6.2f}: mean gap {gap[inside].mean(0).round(3)}"
                )
            for name, shape in zip(names, shapes, strict=True):
                motion = np.linalg.norm(shape - target, axis=1)
                moving = motion >= 0.25 * motion.max()
                middle, largest = np.median(distance[moving]), distance[moving].max()
                print(f"   {name:25s} {moving.sum():5d} moving: gap median {middle:.3f}, "
                      f"largest {largest:.3f}")  # fmt: skip
            if not args.transfer:
                continue
            _, on_source, on_weights = closest_points(truth, source, source_triangles)
            theirs = Correspondence(
                SurfaceBinding(source_triangles[on_source], on_weights), found.distance, 0.0
            )
            for label, correspondence in (("our", found), ("the data's", theirs)):
                pair = Transfer(
                    source, target, faces, target_faces=polygons[size],
                    correspondence=correspondence,
                )  # fmt: skip
                figures = [
                    rel(pair.solve(shape).positions, reference, target, is_expression)
                    for shape, reference, is_expression in zip(
                        deformed, shapes, expression, strict=True
                    )
                ]
                print(f"   transfer through {label} binding: "
                      + " ".join(f"{f:.3f}" for f in figures))  # fmt: skip
                for figure, is_expression in zip(figures, expression, strict=True):
                    means.setdefault((size, label, is_expression), []).append(figure)
    for (size, label, is_expression), figures in sorted(means.items()):
        group = "expressions" if is_expression else "poses"
        print(f"{size} through {label} binding, {group}: mean rel {np.mean(figures):.3f}")


if __name__ == "__main__":
    main()
