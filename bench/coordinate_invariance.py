# SPDX-License-Identifier: GPL-3.0-or-later
"""Which frames the source's gradients and offsets are taken in: every variant measured.

    python bench/coordinate_invariance.py             # the table (about 15 minutes)
    python bench/coordinate_invariance.py --arap      # with the rotation-invariant regulariser
                                                      # (about 40 minutes more)
    python bench/coordinate_invariance.py --only 0 5  # some rows

Cases: makehuman_crosspose_dev.npz (12 poses on targets standing in another rest pose,
8 expressions on a lowered and turned head, 4 controls in the source's own rest pose) and the
same-pose MakeHuman cases of makehuman_dev.npz (body 0 onto bodies 1 and 2: walk, wave, four
expression units). Each cell is the mean over a group of ``rel = RMS |Y - GT| / RMS |GT - T|``
(poses and controls after a rigid fit of Y onto GT, expressions as they lie), then the median
of the stretch solve's iterations. Writes bench/results/coordinate_invariance.md.

The rows replace the rotation field of :mod:`solver.local_frames` (or the regulariser) by
each variant through a subclass of ``TargetSetup`` (a ``Transfer``'s ``setup_class``); nothing
here changes the shipped solver.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from cases import SHARED, axis_angle, composed, crosspose, makehuman

from solver import Transfer, chained_frames
from solver.deformation_gradient import deformation_gradients
from solver.local_frames import (
    DEAD_ZONE_DEGREES,
    SMOOTHING_LENGTH,
    RotationField,
    corner_weights,
    dead_zone_factor,
    diffusion_length,
    diffusion_system,
    rest_rotation_field,
    vertex_means,
)
from solver.matrices_3x3 import polar_rotations, rotation_angles, scale_rotations
from solver.mesh_geometry import spring_lengths
from solver.sparse_factorization import FactorizedSPD
from solver.spring_energy import SpringEnergy
from solver.target_setup import TargetSetup

HERE = Path(__file__).resolve().parent
GROUPS = (
    ("cross-pose poses", "crosspose pose"),
    ("cross-pose expressions", "crosspose expr"),
    ("cross-pose controls", "crosspose control"),
    ("composed poses", "composed"),
    ("same-pose poses", "makehuman walk|makehuman wave"),
    ("same-pose expressions", "makehuman m|makehuman e"),
)


# -- rotation fields ----------------------------------------------------------------------------


def _aligned_source(t: TargetSetup) -> np.ndarray:
    return t.source_rest @ t.alignment.rotation.T


def _length(t: TargetSetup) -> float:
    """The shipped field's smoothing length on this target."""
    return diffusion_length(t.gradient)


def _corner_means(t: TargetSetup, per_triangle: np.ndarray) -> np.ndarray:
    """Area-weighted means of per-triangle (t, 3, 3) matrices at every vertex, and the mass."""
    weights, mass = corner_weights(t.triangles, t.gradient.triangle_areas, t.n_vertices)
    return vertex_means(weights, mass, per_triangle).reshape(-1, 3, 3), mass


def field_from_vertices(t: TargetSetup, vertex: np.ndarray, dead_zone) -> RotationField:
    """A field from vertex rotations, with the dead zone and triangle rotations as shipped."""
    angle = rotation_angles(vertex)
    keep = dead_zone_factor(angle, dead_zone) if dead_zone else np.ones(len(vertex))
    turned = keep > 0
    vertex = np.where(turned[:, None, None], scale_rotations(vertex, keep), np.eye(3))
    tri = t.triangles
    triangle_turned = turned[tri].any(axis=1) & t.gradient.valid
    triangle = np.broadcast_to(np.eye(3), (len(tri), 3, 3)).copy()
    triangle[triangle_turned] = polar_rotations(vertex[tri[triangle_turned]].sum(axis=1))
    return RotationField(
        vertex, triangle, turned, triangle_turned, np.degrees(keep * angle), _length(t)
    )


def shipped(smoothing=SMOOTHING_LENGTH, dead_zone=DEAD_ZONE_DEGREES):
    def make(t: TargetSetup) -> RotationField:
        return rest_rotation_field(
            _aligned_source(t),
            t.target_rest,
            t.triangles,
            t.gradient,
            t.laplacian_dg,
            smoothing_length=smoothing,
            dead_zone_degrees=dead_zone or (0.0, 0.0),
            hierarchy=t.hierarchy,
        )

    return make


def per_triangle(t: TargetSetup) -> RotationField:
    """Each triangle turned by the polar rotation of its own rest-to-rest gradient."""
    usable = t.gradient.valid
    rotations = polar_rotations(
        deformation_gradients(_aligned_source(t), t.target_rest, t.triangles, usable)
    )
    vertex = polar_rotations(_corner_means(t, rotations)[0] + 1e-12 * np.eye(3))
    degrees = np.degrees(rotation_angles(vertex))
    return RotationField(
        vertex, rotations, np.ones(t.n_vertices, bool), usable, degrees, _length(t)
    )


def diffused_rotations(dead_zone=DEAD_ZONE_DEGREES):
    """Per-triangle polar rotations first, then diffused, then projected again."""

    def make(t: TargetSetup) -> RotationField:
        usable = t.gradient.valid
        rotations = polar_rotations(
            deformation_gradients(_aligned_source(t), t.target_rest, t.triangles, usable)
        )
        mean, mass = _corner_means(t, rotations)
        system, lumped = diffusion_system(mass, t.laplacian_dg, _length(t))
        mean = FactorizedSPD(system).solve(lumped[:, None] * mean.reshape(-1, 9))
        mean = mean.reshape(-1, 3, 3)
        return field_from_vertices(t, polar_rotations(mean + 1e-12 * np.eye(3)), dead_zone)

    return make


def ring_fits(rings: int, dead_zone=DEAD_ZONE_DEGREES):
    """Patches: the rigid (Kabsch) fit of source onto target over each vertex's k rings."""

    def make(t: TargetSetup) -> RotationField:
        source, target = _aligned_source(t), t.target_rest
        step = t.mesh.adjacency.astype(np.float64) + sp.identity(t.n_vertices)
        reach = sp.identity(t.n_vertices, format="csr")
        for _ in range(rings):
            reach = reach @ step
            reach.data[:] = 1.0
        reach = sp.csr_matrix(reach)
        count = np.asarray(reach.sum(axis=1)).ravel()
        mean_s = reach @ source / count[:, None]
        mean_t = reach @ target / count[:, None]
        products = reach @ np.einsum("vi,vj->vij", target, source).reshape(-1, 9)
        cov = products.reshape(-1, 3, 3) - count[:, None, None] * np.einsum(
            "vi,vj->vij", mean_t, mean_s
        )
        return field_from_vertices(t, polar_rotations(cov), dead_zone)

    return make


def world(t: TargetSetup) -> RotationField:
    n, m = t.n_vertices, len(t.triangles)
    eye = np.eye(3)
    return RotationField(
        np.broadcast_to(eye, (n, 3, 3)).copy(),
        np.broadcast_to(eye, (m, 3, 3)).copy(),
        np.zeros(n, bool),
        np.zeros(m, bool),
        np.zeros(n),
        _length(t),
    )


class Rig:
    """MakeHuman's own bone rotations (makehuman_rig_dev.npz): the field a rig would give."""

    def __init__(self) -> None:
        d = np.load(SHARED / "makehuman" / "makehuman_rig_dev.npz")
        self.bones = list(d["bone_names"])
        self.parent = d["bone_parent"]
        self.weights = np.zeros((len(d["rest"][0]), len(self.bones)))
        np.add.at(self.weights, (d["weight_vertex"], d["weight_bone"]), d["weight_value"])
        spec = np.load(SHARED / "makehuman" / "makehuman_crosspose_dev.npz")["pose_spec_json"]
        self.poses = json.loads(str(spec))

    def vertex_rotations(self, pose: str) -> np.ndarray:
        local = [np.eye(3)] * len(self.bones)
        for bone, (axis, degrees) in self.poses.get(pose, {}).items():
            local[self.bones.index(bone)] = axis_angle(axis, degrees)
        chain: list[np.ndarray] = []
        for b in range(len(self.bones)):
            chain.append(local[b] if self.parent[b] < 0 else chain[self.parent[b]] @ local[b])
        return polar_rotations(np.einsum("vb,bij->vij", self.weights, np.array(chain)))


def rig_field(rig: Rig, pose: str):
    def make(t: TargetSetup) -> RotationField:
        # The solver takes the source's gradients in the globally aligned axes; the rig's
        # rotations are absolute, so the alignment is undone first.
        vertex = rig.vertex_rotations(pose) @ t.alignment.rotation.T
        return field_from_vertices(t, vertex, None)

    return make


# -- the rotation-invariant regulariser -----------------------------------------------------------


class RotationFreeRegularizer(SpringEnergy):
    """Springs plus ``c sum_t A_t min_R |grad x - R U_t|^2``: each triangle matches only the
    stretch ``U_t`` of its transferred gradient, in whatever rotation suits it (ARAP style)."""

    def attach(self, operator, jacobians: np.ndarray, weight: float) -> None:
        lay = self.layout
        rotation = polar_rotations(jacobians)
        stretch = np.transpose(rotation, (0, 2, 1)) @ jacobians
        self.wanted = operator.tangent_projector @ stretch
        g = operator.matrix.tocsc()
        self.g_free = g[:, lay.free_index].tocsr()
        self.g_free_t = self.g_free.T.tocsr()
        fixed = lay.fixed_positions[lay.fixed_index]
        self.g_fixed = g[:, lay.fixed_index] @ fixed if len(lay.fixed_index) else 0.0
        self.area, self.weight = operator.area, weight

    def _rotation_free(self, y: np.ndarray, with_gradient: bool):
        grad = (self.g_free @ y + self.g_fixed).reshape(-1, 3, 3)
        best = polar_rotations(np.transpose(grad, (0, 2, 1)) @ self.wanted)
        gap = grad - self.wanted @ np.transpose(best, (0, 2, 1))
        e = 0.5 * self.weight * float(np.einsum("t,tij,tij->", self.area, gap, gap))
        if not with_gradient:
            return e, None
        return e, self.weight * (self.g_free_t @ (self.area[:, None, None] * gap).reshape(-1, 3))

    def energy(self, y):
        return super().energy(y) + self._rotation_free(y, False)[0]

    def energy_gradient(self, y):
        e, g = super().energy_gradient(y)
        e_r, g_r = self._rotation_free(y, True)
        return e + e_r, g + g_r


# -- the runs -----------------------------------------------------------------------------------


class VariantSetup(TargetSetup):
    """A ``TargetSetup`` whose rotation field (and optionally regulariser) is the variant's."""

    make_field = None
    rotation_free = False
    own_frames = False

    def find_frames(self) -> RotationField:
        return type(self).make_field(self)

    def turn_gradients(self, source, frames):
        if self.own_frames:  # each gradient by its own triangle's turn, R Q R^T
            return frames.turn_gradients(source.gradients)
        return super().turn_gradients(source, frames)

    def energy(self, layout, shape, center, triangle_weights=None):
        if not self.rotation_free:
            return super().energy(layout, shape, center, triangle_weights)
        rest = self.rest_lengths(spring_lengths(shape.deformed, self.springs.pairs), shape.ratio)
        stiffness = 1.0 / np.maximum(rest, 1e-3 * self.edge_scale)
        energy = RotationFreeRegularizer(layout, rest, stiffness)
        energy.attach(
            self.gradient,
            shape.jacobians[self.gradient.triangle_index],
            self.regularization_weight,
        )
        return energy


def all_cases():
    out = [c for g in ("pose", "expr", "control") for c in crosspose(g)]
    return out + composed() + makehuman(targets=(1, 2))


def pose_of(case) -> str:
    """The rig pose a case's target stands in ("t_pose", "head_down"; "rest" if its own)."""
    if not case.name.startswith("crosspose"):
        return "rest"
    return case.name.split()[-1].split("+")[0]


def run_row(
    label, field, cases, *, method="stretch", options=None, answer=None, free=False, own=False,
    chain=None,
):  # fmt: skip
    saved = {name: getattr(chained_frames, name) for name in (chain or {})}
    for name, value in (chain or {}).items():
        setattr(chained_frames, name, value)
    try:
        return _run_row(label, field, cases, method, options, answer, free, own)
    finally:
        for name, value in saved.items():
            setattr(chained_frames, name, value)


def _run_row(label, field, cases, method, options, answer, free, own):
    rel: dict[str, list[float]] = {}
    iterations: dict[str, list[int]] = {}
    seconds = []
    for case in cases:
        make = field(case) if callable(field) and getattr(field, "per_case", False) else field
        setup = type(
            "V",
            (VariantSetup,),
            {"make_field": staticmethod(make), "rotation_free": free, "own_frames": own},
        )
        variant = type("VariantTransfer", (Transfer,), {"setup_class": setup})
        t = variant(case.source_rest, case.target_rest, case.faces, **(options or {}))
        start = time.perf_counter()
        if answer is not None:
            positions, its = answer(t, case), 0
        else:
            result = t.solve(case.source_deformed, method=method)
            positions, its = result.positions, result.info.iterations
        seconds.append(time.perf_counter() - start)
        group = next(
            name
            for name, prefix in GROUPS
            if any(case.name.startswith(p) for p in prefix.split("|"))
        )
        rel.setdefault(group, []).append(case.relative_error(positions))
        iterations.setdefault(group, []).append(its)
    cells = [
        f"{statistics.mean(rel[g]):.4f} ({statistics.median(iterations[g]):.0f})"
        if g in rel
        else "-"
        for g, _ in GROUPS
    ]
    return f"| {label} | " + " | ".join(cells) + f" | {statistics.median(seconds):.2f} |"


def local_offsets(t: Transfer, case) -> np.ndarray:
    """The commercial tools' "local rotation" delta transfer: T + R (S~ - S), unscaled."""
    offsets = (case.source_deformed - case.source_rest) @ t.alignment.rotation.T
    return case.target_rest + t.frames.turn_offsets(offsets)


def plain_offsets(t: Transfer, case) -> np.ndarray:
    return case.target_rest + (case.source_deformed - case.source_rest)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--arap", action="store_true")
    parser.add_argument("--only", nargs="*", type=int)
    parser.add_argument("--output", default=str(HERE / "results" / "coordinate_invariance.md"))
    args = parser.parse_args()
    cases = all_cases()
    if not cases:
        raise SystemExit(f"the MakeHuman data is not in {SHARED}")
    rig = Rig()

    def by_pose(case):
        return rig_field(rig, pose_of(case))

    by_pose.per_case = True
    chosen = shipped()
    rows = [
        ("offset copy, world axes", world, {"answer": plain_offsets}),
        ("local-rotation offsets T + R (S~ - S), shipped field", chosen, {"answer": local_offsets}),
        ("deformation gradient (Sumner), world axes", world, {"method": "deformation_gradient"}),
        (
            "deformation gradient, per-triangle polar frames",
            per_triangle,
            {"method": "local_deformation_gradient"},
        ),
        ("deformation gradient, shipped field", chosen, {"method": "local_deformation_gradient"}),
        (
            "deformation gradient, the rig's own rotations",
            by_pose,
            {"method": "local_deformation_gradient"},
        ),
        ("stretch, world axes (the default before)", world, {}),
        ("stretch, per-triangle polar frames", per_triangle, {}),
        ("stretch, diffused gradients h=0.035, no dead zone", shipped(0.035, None), {}),
        ("stretch, diffused gradients h=0.07, no dead zone", shipped(0.07, None), {}),
        ("stretch, diffused gradients h=0.14, no dead zone", shipped(0.14, None), {}),
        ("stretch, h=0.07, dead zone 4-8 degrees", shipped(0.07, (4.0, 8.0)), {}),
        ("stretch, h=0.07, dead zone 6-12 degrees", shipped(0.07, (6.0, 12.0)), {}),
        ("stretch, h=0.07, dead zone 8-16 degrees", shipped(0.07, (8.0, 16.0)), {}),
        ("**stretch, h=0.07, dead zone 10-20 degrees, chained (shipped)**", chosen, {}),
        ("stretch, shipped field, each gradient in its own frame R Q R^T", chosen, {"own": True}),
        ("stretch, chained, joint reach 0", chosen, {"chain": {"JOINT_REACH": 0.0}}),
        ("stretch, chained, joint reach 0.75", chosen, {"chain": {"JOINT_REACH": 0.75}}),
        ("stretch, chained, joint reach 3", chosen, {"chain": {"JOINT_REACH": 3.0}}),
        (
            "stretch, chained, ramp 3 degrees/length",
            chosen,
            {"chain": {"RAMP_DEGREES_PER_LENGTH": 3.0}},
        ),
        (
            "stretch, chained, ramp 8 degrees/length",
            chosen,
            {"chain": {"RAMP_DEGREES_PER_LENGTH": 8.0}},
        ),
        (
            "stretch, chained, source rotations undiffused",
            chosen,
            {"chain": {"SOURCE_SMOOTHING_SHARE": 0.0}},
        ),
        ("stretch, h=0.07, dead zone 12-24 degrees", shipped(0.07, (12.0, 24.0)), {}),
        ("stretch, h=0.035, dead zone 10-20 degrees", shipped(0.035, (10.0, 20.0)), {}),
        ("stretch, h=0.105, dead zone 10-20 degrees", shipped(0.105, (10.0, 20.0)), {}),
        ("stretch, diffused polar rotations, dead zone 10-20", diffused_rotations(), {}),
        ("stretch, 6-ring rigid fits (patches), dead zone 10-20", ring_fits(6), {}),
        ("stretch, 10-ring rigid fits (patches), dead zone 10-20", ring_fits(10), {}),
        ("stretch, the rig's own rotations", by_pose, {}),
        (
            "stretch, shipped field, regularization 0.01",
            chosen,
            {"options": {"regularization": 0.01}},
        ),
        (
            "stretch, shipped field, regularization 0.05",
            chosen,
            {"options": {"regularization": 0.05}},
        ),
        (
            "stretch, shipped field, regularization 0.1",
            chosen,
            {"options": {"regularization": 0.1}},
        ),
        (
            "stretch, world axes, regularization 0 (the paper's pure springs)",
            world,
            {"options": {"regularization": 0.0}},
        ),
    ]
    if args.arap:
        rows.append(
            (
                "stretch, rotation-free regulariser (ARAP style), shipped field's start",
                chosen,
                {"free": True, "options": {"repair_inversions": False}},
            )
        )
    header = (
        "| variant | " + " | ".join(g for g, _ in GROUPS) + " | median seconds |\n"
        "|---|" + "---|" * len(GROUPS) + "---|"
    )
    lines = [header]
    print(header, flush=True)
    for index, (label, field, extra) in enumerate(rows):
        if args.only and index not in args.only:
            continue
        line = run_row(label, field, cases, **extra)
        lines.append(line)
        print(line, flush=True)
    Path(args.output).write_text(
        "# Coordinate invariance: every variant (bench/coordinate_invariance.py)\n\n"
        "Mean rel over each group, median iterations of the stretch solve in brackets.\n\n"
        + "\n".join(lines)
        + "\n"
    )


if __name__ == "__main__":
    main()
