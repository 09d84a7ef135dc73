# SPDX-License-Identifier: GPL-3.0-or-later
"""A first measurement for targets of another topology (issue 20): register, transfer, bind.

    python bench/other_topology_prototype.py            # every case of makehuman_difftopo_dev

Not product code: a prototype of one route, measured against the baselines the data's README
gives, to choose the design by numbers. For each case (S, Sd on the base mesh; T, GT on a
MakeHuman proxy of its own topology):

1. the source is registered onto the target: centroids and a scale per axis, then a non-rigid
   fit that keeps the source's own Laplacian detail while its vertices are pulled to
   their closest points on the target, stiffness decreasing (Sumner and Popovic 2004's
   correspondence phase in its simplest form, no markers);
2. the same-topology transfer (``solver.transfer``, the default stretch method) from S, Sd onto
   the registered source S';
3. each target vertex is bound to its closest point on S' (barycentric, plus an offset along the
   triangle's frame) and read back on the transferred S'.

A second route uses the same binding the other way: each target vertex's source triangle and
barycentric weights, read on S and on Sd, make a source of the target's own topology (S_T,
Sd_T), and the same-topology transfer runs from it onto T itself, on the target's own springs
and frames. It is also run with the data's stored binding (MakeHuman's own, made by hand for
each proxy) instead of the registration's: not something a method gets, only the ceiling of
that route when the correspondence is right.

Printed and written (``bench/results/other_topology_prototype.md``): rel per case, poses after
a rigid fit and expressions raw, for this route, for the closest-point offset copy (the README's
reference figures), and for the same binding read on the source itself, without registration
(what a Surface Deform bind on the unregistered source does).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cases  # noqa: F401  (puts the repository root on sys.path, for solver)
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from solver import transfer
from solver.rigid_alignment import fit_rigid
from solver.surface_correspondence import (
    FITS_PER_STIFFNESS,
    STIFFNESS,
    closest_points,
    fit_onto,
    uniform_laplacian,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "makehuman"
RESULTS = Path(__file__).resolve().parent / "results" / "other_topology_prototype.md"


def frames(vertices: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(f, 3, 3): per triangle, columns edge 1, edge 2 and the unit normal (MakeHuman's frame)."""
    e1 = vertices[tri[:, 1]] - vertices[tri[:, 0]]
    e2 = vertices[tri[:, 2]] - vertices[tri[:, 0]]
    normal = np.cross(e1, e2)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    return np.stack([e1, e2, normal], axis=2)


def polar_rotation(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


class Binding:
    """Each target vertex as a point on a triangle of a source-topology mesh, plus an offset
    kept in that triangle's rotation (MakeHuman's own proxy convention)."""

    def __init__(self, target: np.ndarray, host: np.ndarray, faces: np.ndarray) -> None:
        self.faces = faces
        point, self.face, self.weights = closest_points(target, host, faces)
        self.host_frames = frames(host, faces[self.face])
        self.offset = target - point

    def on_source(self, source: np.ndarray, deformed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The target's vertices as points of the source surface, at rest and deformed: a
        source of the target's own topology."""
        tri = self.faces[self.face]
        return tuple(
            np.einsum("ij,ijk->ik", self.weights, shape[tri]) for shape in (source, deformed)
        )

    def read(self, host_deformed: np.ndarray) -> np.ndarray:
        tri = self.faces[self.face]
        base = np.einsum("ij,ijk->ik", self.weights, host_deformed[tri])
        gradient = frames(host_deformed, tri) @ np.linalg.inv(self.host_frames)
        return base + np.einsum("ijk,ik->ij", polar_rotation(gradient), self.offset)


class StoredBinding(Binding):
    """The data's own binding of each target vertex to three source vertices (for the ceiling
    of the route that transfers on the target's own mesh: a method never gets it)."""

    def __init__(self, vertices: np.ndarray, weights: np.ndarray) -> None:
        self.faces, self.face, self.weights = vertices, np.arange(len(vertices)), weights


def register(
    source: np.ndarray,
    faces: np.ndarray,
    target: np.ndarray,
    target_faces: np.ndarray,
    two_way: bool = False,
) -> np.ndarray:
    """The source's vertices moved onto the target's surface, keeping the source's detail.

    With ``two_way``, the product's fit (:func:`solver.surface_correspondence.fit_onto`): each
    target vertex also pulls its closest point of the source. Without, only the source's
    vertices are pulled: the same scale per axis first, then the same stiffness schedule.
    """
    if two_way:
        return fit_onto(source, faces, target, target_faces)
    moved = (source - source.mean(0)) * (target.std(0) / source.std(0)) + target.mean(0)
    laplacian = uniform_laplacian(len(source), faces)
    lap2 = (laplacian.T @ laplacian).tocsc()
    detail = lap2 @ moved
    for stiffness in STIFFNESS:
        system = splu((stiffness * lap2 + sp.identity(len(source))).tocsc())
        for _ in range(FITS_PER_STIFFNESS):
            pull, _, _ = closest_points(moved, target, target_faces)
            moved = system.solve(stiffness * detail + pull)
    return moved


def rel(result, reference, rest, expression: bool) -> float:
    if not expression:
        result = fit_rigid(result, reference).apply(result)
    motion = np.sqrt(np.mean(np.sum((reference - rest) ** 2, 1)))
    return float(np.sqrt(np.mean(np.sum((result - reference) ** 2, 1))) / motion)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--two-way", action="store_true", help="the two-way pull (about 2x time)")
    args = parser.parse_args()
    data = np.load(DATA / "makehuman_difftopo_dev.npz")
    source = data["S"].astype(np.float64)
    faces = data["base_faces_tri"]
    rows = []
    kinds = []
    registered: dict[str, tuple] = {}
    errors: dict[str, tuple[float, float]] = {}
    for c, name in enumerate(data["case_names"]):
        group = str(data["group_names"][data["case_group"][c]])
        d = int(data["case_deform"][c])
        expression = str(data["deform_kind"][d]) != "pose"
        kinds.append(expression)
        target = data[f"{group}_T"].astype(np.float64)
        reference = data[f"{group}_GT"][d].astype(np.float64)
        deformed = data["Sd"][d].astype(np.float64)
        if group not in registered:
            started = time.perf_counter()
            host = register(source, faces, target, data[f"{group}_faces_tri"], args.two_way)
            binding = Binding(target, host, faces)
            registered[group] = (host, binding, time.perf_counter() - started)
            # How far each target vertex's point on the source is from where the data's own
            # binding puts it (both read on S): the correspondence's error.
            stored = StoredBinding(data[f"{group}_ref_vIdxs"], data[f"{group}_weights"])
            apart = np.linalg.norm(
                binding.on_source(source, source)[0] - stored.on_source(source, source)[0], axis=1
            )
            errors[group] = (float(np.median(apart)), float(np.percentile(apart, 90)))
        host, binding, setup_seconds = registered[group]
        started = time.perf_counter()
        host_deformed = transfer(source, deformed, host, faces)
        ours = binding.read(host_deformed)
        seconds = time.perf_counter() - started
        _, nearest = cKDTree(source).query(target)
        offset_copy = target + (deformed - source)[nearest]
        unregistered = Binding(target, source, faces).read(deformed)
        target_faces = data[f"{group}_faces_tri"]
        on_target = transfer(*binding.on_source(source, deformed), target, target_faces)
        stored = StoredBinding(data[f"{group}_ref_vIdxs"], data[f"{group}_weights"])
        on_target_stored = transfer(*stored.on_source(source, deformed), target, target_faces)
        row = (
            str(name),
            rel(ours, reference, target, expression),
            rel(on_target, reference, target, expression),
            rel(on_target_stored, reference, target, expression),
            rel(offset_copy, reference, target, expression),
            rel(unregistered, reference, target, expression),
            setup_seconds,
            seconds,
        )
        rows.append(row)
        figures = " ".join(f"{v:.3f}" for v in row[1:6])
        print(f"{row[0]:58s} {figures}  {row[6]:.1f} s + {row[7]:.1f} s", flush=True)
    lines = [
        "Targets of another topology, a first route (`bench/other_topology_prototype.py`): the "
        "source registered onto the target, the same-topology transfer onto it, each target "
        "vertex bound to it. rel: poses after a rigid fit, expressions raw.",
        "",
        "| case | register + transfer + bind | register, then transfer on the target's own "
        "mesh | the same with the data's stored binding (the route's ceiling) | closest-vertex "
        "offset copy | bind to the unregistered source | registration and binding, s | "
        "transfer and read, s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        "| "
        + " | ".join([r[0], *(f"{v:.3f}" for v in r[1:6]), f"{r[6]:.1f}", f"{r[7]:.1f}"])
        + " |"
        for r in rows
    ]
    for label, column in (("poses", False), ("expressions", True)):
        chosen = [r for r, e in zip(rows, kinds, strict=True) if e == column]
        means = " / ".join(f"{np.mean([r[k] for r in chosen]):.3f}" for k in range(1, 6))
        lines.append(f"\nMeans, {label} (columns in order): {means}")
    lines.append("\nCorrespondence error (dm; a target vertex's point on the source against the")
    lines.append("stored binding's, both on S), median / 90th percentile:")
    lines += [f"- {group}: {a:.3f} / {b:.3f}" for group, (a, b) in errors.items()]
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
