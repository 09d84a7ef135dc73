# SPDX-License-Identifier: GPL-3.0-or-later
"""Procedural test meshes of any size: capped tubes, a bend deformer, icospheres, and the
cylinder Blender adds, whose caps are single n-gons.

The bent-tube case stands in for a limb: the source is a round tube, the target a tube of the
same topology with a bulging, flattened profile, the source is bent by a bend deformer, and
the same bend applied to the target is the reference a transfer should come close to.

The cross-pose cases stand the target in another rest pose: its tube is bent at a lower
"joint" first (a shoulder, a neck), the source is deformed higher up (an elbow bent sideways,
a bump sculpted on the "head"), and the reference is the same deformation made on the
target's own unposed tube, then posed: the deformation in the limb's own frame.

Used by the benchmarks and the tests, not shipped with the extension. It imports ``solver``
as a top-level package: the repository root must be on ``sys.path`` (bench/cases.py and
tests/conftest.py put it there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.mesh_topology import Polygons, unique_pairs
from solver.rigid_alignment import fit_rigid


def tube(
    rings: int,
    segments: int,
    length: float = 4.0,
    radius: float = 0.5,
    profile=None,
) -> tuple[np.ndarray, Polygons]:
    """Closed tube along +z: ``rings`` rings of ``segments`` vertices, quads between rings,
    triangle fans to one centre vertex on each cap.

    ``profile(z, angle) -> (rx, ry)`` scales the ring at height ``z`` (0..length) per direction;
    the connectivity never depends on it.
    """
    z = np.linspace(0.0, length, rings)
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    zz, aa = np.meshgrid(z, angle, indexing="ij")
    rx = ry = np.full_like(zz, radius)
    if profile is not None:
        rx, ry = profile(zz, aa)
    ring = np.stack([rx * np.cos(aa), ry * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    positions = np.vstack([ring, [[0.0, 0.0, 0.0], [0.0, 0.0, length]]])
    bottom, top = rings * segments, rings * segments + 1
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = r * segments + s
    b = r * segments + (s + 1) % segments
    quads = np.stack([a, b, b + segments, a + segments], axis=-1).reshape(-1, 4)
    s = np.arange(segments)
    cap_bottom = np.stack([np.full(segments, bottom), (s + 1) % segments, s], axis=1)
    last = (rings - 1) * segments
    cap_top = np.stack([np.full(segments, top), last + s, last + (s + 1) % segments], axis=1)
    sizes = np.concatenate([np.full(len(quads), 4), np.full(2 * segments, 3)])
    indices = np.concatenate([quads.ravel(), cap_bottom.ravel(), cap_top.ravel()])
    return positions, Polygons(sizes, indices)


def bend(
    positions: np.ndarray, angle: float, start: float, end: float, axis_offset: float = 0.0
) -> np.ndarray:
    """Bend about the y axis: z below ``start`` stays, the span ``start..end`` curls along a
    circular arc turning by ``angle`` radians, and everything above follows rigidly.
    """
    p = np.asarray(positions, dtype=np.float64)
    x, y, z = p[:, 0] - axis_offset, p[:, 1], p[:, 2]
    span = end - start
    radius = span / angle
    t = np.clip((z - start) / span, 0.0, 1.0)
    theta = t * angle
    beyond = np.maximum(z - end, 0.0)
    # Arc of radius (radius - x) around the centre (radius, start), then straight beyond.
    cx = radius
    out_x = cx - (cx - x) * np.cos(theta) + beyond * np.sin(angle)
    out_z = start + (cx - x) * np.sin(theta) + beyond * np.cos(angle)
    below = z < start
    out_x = np.where(below, x, out_x)
    out_z = np.where(below, z, out_z)
    return np.stack([out_x + axis_offset, y, out_z], axis=1)


def bump(positions: np.ndarray, towards: float, height: float = 0.15) -> np.ndarray:
    """A bump pushed ``height`` out of a :func:`tube`'s side at angle ``towards`` (radians
    about z from the x axis), halfway up a tube of length 4; the rest stays."""
    p = np.asarray(positions, dtype=np.float64)
    angle = np.arctan2(p[:, 1], p[:, 0])
    radius = np.hypot(p[:, 0], p[:, 1])
    apart = np.angle(np.exp(1j * (angle - towards)))
    weight = np.clip(1 - (apart / 0.6) ** 2 - ((p[:, 2] - 2.0) / 0.6) ** 2, 0, None)
    weight[radius < 1e-9] = 0.0
    out = p.copy()
    out[:, :2] += (height * weight / np.maximum(radius, 1e-9))[:, None] * p[:, :2]
    return out


def bend_toward(
    positions: np.ndarray, angle: float, start: float, end: float, azimuth: float
) -> np.ndarray:
    """:func:`bend` in the plane at ``azimuth`` radians about z from the x axis (0: bend
    towards +x about y, as :func:`bend`; pi/2: towards +y about -x)."""
    c, s = np.cos(azimuth), np.sin(azimuth)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return bend(np.asarray(positions, dtype=np.float64) @ turn, angle, start, end) @ turn.T


@dataclass(frozen=True)
class TransferCase:
    """Source reference, source deformed, target reference, a reference result, faces.

    ``expression`` cases are measured where they lie (a static region holds them in place);
    the others after a rigid fit onto the reference, as nothing holds a posed body there.
    ``ratio`` is the ratio the case is transferred at (its reference is that fraction of the
    deformation).
    """

    name: str
    source_rest: np.ndarray
    source_deformed: np.ndarray
    target_rest: np.ndarray
    reference: np.ndarray
    faces: Polygons
    expression: bool = False
    ratio: float = 1.0

    def relative_error(self, result: np.ndarray) -> float:
        """``rel = RMS |Y - reference| / RMS |reference - T|`` over the vertices, after a rigid
        fit of ``Y`` onto the reference unless the case is an expression: comparable between
        cases of any size and motion (1 is as far off as not moving at all)."""
        result = np.asarray(result, dtype=np.float64)
        if not self.expression:
            result = fit_rigid(result, self.reference).apply(result)
        motion = np.sqrt(np.mean(np.sum((self.reference - self.target_rest) ** 2, axis=1)))
        error = np.sqrt(np.mean(np.sum((result - self.reference) ** 2, axis=1)))
        return float(error / motion)


def bent_tube_case(vertices: int, angle_degrees: float = 90.0) -> TransferCase:
    """A bent-tube case with about ``vertices`` vertices (rings about 4x the segments)."""
    segments = max(8, round(float(np.sqrt(vertices / 4.0))))
    rings = max(3, round(vertices / segments))
    length, radius = 4.0, 0.5

    def target_profile(z, a):
        bulge = 1.0 + 0.3 * np.exp(-(((z - 1.3) / 0.5) ** 2)) + 0.15 * np.sin(2.5 * z) ** 2
        return radius * bulge * 1.1, radius * bulge * 0.9

    source, faces = tube(rings, segments, length, radius)
    target, _ = tube(rings, segments, length, radius, profile=target_profile)
    angle = np.radians(angle_degrees)
    # Bend radius 1.6 / (pi/2) ~ 1.0 stays above every ring radius (<= 0.8): nothing folds.
    source_bent = bend(source, angle, 1.2, 2.8)
    target_bent = bend(target, angle, 1.2, 2.8)
    return TransferCase(f"bent tube {len(source)}", source, source_bent, target, target_bent, faces)


def _cross_pose_tubes(vertices: int) -> tuple[np.ndarray, np.ndarray, Polygons]:
    """A round source tube and a target of another build (gently bulging, flattened)."""
    segments = max(8, round(float(np.sqrt(vertices / 6.0))))
    rings = max(3, round(vertices / segments))
    length, radius = 6.0, 0.5

    def build(z, a):
        bulge = 1.0 + 0.15 * np.exp(-(((z - 3.0) / 1.0) ** 2))
        return radius * bulge * 1.1, radius * bulge * 0.95

    source, faces = tube(rings, segments, length, radius)
    target, _ = tube(rings, segments, length, radius, profile=build)
    return source, target, faces


def cross_pose_limb_case(vertices: int = 3000, pose_degrees: float = 60.0) -> TransferCase:
    """An "elbow" bent sideways on a target whose "arm" points another way.

    The target stands with its tube bent by ``pose_degrees`` at z in [1.5, 2.5] (towards +x);
    the source bends its own straight tube by 70 degrees at z in [3.5, 4.5] towards +y, across
    that plane. The reference bends the target's unposed tube the same way, then poses it.
    """
    return _two_joint_case("cross-pose limb", vertices, pose_degrees, (1.5, 2.5), 70.0, (3.5, 4.5))


def cross_pose_parent_case(vertices: int = 3000, pose_degrees: float = 60.0) -> TransferCase:
    """A "waist" bent on a target whose "arm" further up points another way.

    The target stands with its tube bent by ``pose_degrees`` at z in [3.5, 4.5] (its upper
    part turned towards +x); the source bends its own straight tube by 50 degrees lower down,
    at z in [1.5, 2.5], towards +y. The joint the source bends carries the target's turned
    part along as it stands: the reference poses the target first, then bends its waist.
    """
    return _two_joint_case(
        "cross-pose parent joint", vertices, pose_degrees, (3.5, 4.5), 50.0, (1.5, 2.5)
    )


def _two_joint_case(
    name: str,
    vertices: int,
    pose_degrees: float,
    pose_at: tuple[float, float],
    bend_degrees: float,
    bend_at: tuple[float, float],
) -> TransferCase:
    """The target posed at one joint (towards +x), the source bent at another (towards +y).

    The reference bends the target's unposed tube at both joints, the upper one first: a
    joint's bend carries what lies above it as it stands.
    """
    source, target0, faces = _cross_pose_tubes(vertices)

    def bend(points):
        return bend_toward(points, np.radians(bend_degrees), *bend_at, np.pi / 2)

    def stand(points):
        return bend_toward(points, np.radians(pose_degrees), *pose_at, 0.0)

    upper, lower = (bend, stand) if bend_at[0] > pose_at[0] else (stand, bend)
    return TransferCase(
        f"{name} {len(source)}", source, bend(source), stand(target0), lower(upper(target0)), faces
    )


def cross_pose_head_case(vertices: int = 3000, pose_degrees: float = 40.0) -> TransferCase:
    """A bump (an "expression") sculpted on the "head" of a target whose head is lowered.

    The target is the source's own tube with its top bent by ``pose_degrees`` at z in
    [3.5, 4.5] (a lowered head, towards +x), so that only the pose differs; the source pushes
    a patch of its top out sideways (towards +y) and up. The reference sculpts the same bump
    on the unposed tube, then lowers its head.
    """
    source, _, faces = _cross_pose_tubes(vertices)
    target0 = source
    pose = np.radians(pose_degrees)

    def sculpt(points):
        p = np.asarray(points, dtype=np.float64)
        around = np.arctan2(p[:, 1], p[:, 0]) - np.pi / 2
        around = (around + np.pi) % (2 * np.pi) - np.pi
        weight = np.exp(-(((p[:, 2] - 5.2) / 0.35) ** 2) - (around / 0.6) ** 2)
        weight[weight < 1e-3] = 0.0  # beyond the patch nothing moves: a static region
        outward = np.stack([np.cos(around + np.pi / 2), np.sin(around + np.pi / 2), 0 * around], 1)
        return p + weight[:, None] * (0.2 * outward + [0.0, 0.0, 0.1])

    def stand(points):
        return bend_toward(points, pose, 3.5, 4.5, 0.0)

    return TransferCase(
        f"cross-pose head {len(source)}",
        source,
        sculpt(source),
        stand(target0),
        stand(sculpt(target0)),
        faces,
        expression=True,
    )


def icosphere(subdivisions: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere: ``10 * 4**subdivisions + 2`` vertices, triangles outward."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64
    )  # fmt: skip
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )  # fmt: skip
    for _ in range(subdivisions):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        unique, inverse = unique_pairs(e[:, 0], e[:, 1], len(v))
        n = len(v)
        v = np.vstack([v, (v[unique[:, 0]] + v[unique[:, 1]]) / 2.0])
        m = len(f)
        a, b, c = inverse[:m] + n, inverse[m : 2 * m] + n, inverse[2 * m :] + n
        f = np.vstack(
            [np.c_[f[:, 0], a, c], np.c_[f[:, 1], b, a], np.c_[f[:, 2], c, b], np.c_[a, b, c]]
        )
    v *= radius / np.linalg.norm(v, axis=1)[:, None]
    return v, f


def ngon_cylinder(
    segments: int, radius: float = 1.0, depth: float = 2.0
) -> tuple[np.ndarray, Polygons]:
    """The cylinder Blender adds (Add > Mesh > Cylinder): two rings of ``segments`` vertices,
    a quad between them per segment, and each cap one ``segments``-sided polygon; outward."""
    angle = 2.0 * np.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    bottom = np.hstack([ring, np.full((segments, 1), -depth / 2.0)])
    top = np.hstack([ring, np.full((segments, 1), depth / 2.0)])
    s = np.arange(segments)
    t = (s + 1) % segments
    quads = np.stack([s, t, t + segments, s + segments], axis=1)
    sizes = np.concatenate([np.full(segments, 4), [segments, segments]])
    indices = np.concatenate([quads.ravel(), s[::-1], s + segments])
    return np.vstack([bottom, top]), Polygons(sizes, indices)


def rippled_tube_case(vertices: int = 3000, stretch: float = 3.5) -> TransferCase:
    """A tube stretched along its axis onto a target whose skin ripples.

    The source is a round tube; the target's radius ripples along the axis (ridges about two
    rings apart, tilting its triangles by up to some 40 degrees against the tube's axis). The
    source's middle section is stretched ``stretch`` times along the axis: taken in each
    rippled triangle's own frame that stretch is another gradient, so the gradient transfer is
    ambiguous there and the springs decide (:mod:`solver.gradient_ambiguity`). The reference
    stretches the target's section along the axis the same way, ripples and all.
    """
    segments = max(8, round(float(np.sqrt(vertices / 6.0))))
    rings = max(3, round(vertices / segments))
    length, radius = 6.0, 0.5
    spacing = length / (rings - 1)

    def ripples(z, a):
        r = radius * (1.0 + 0.25 * np.sin(np.pi * z / (2.0 * spacing)))
        return r, r

    source, faces = tube(rings, segments, length, radius)
    target, _ = tube(rings, segments, length, radius, profile=ripples)

    def stretched(points):
        z = points[:, 2]
        low, high = 2.0, 3.0
        inside = np.clip(z, low, high) - low
        out = np.array(points, copy=True)
        out[:, 2] = z + (stretch - 1.0) * inside
        return out

    return TransferCase(
        f"rippled tube {len(source)}", source, stretched(source), target, stretched(target), faces
    )
