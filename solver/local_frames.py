# SPDX-License-Identifier: GPL-3.0-or-later
"""The target's own frames: how far each part of the target is turned from the source's rest.

A stretch ratio does not depend on coordinates, but everything else a transfer borrows from the
source does: a deformation gradient, an offset, the normal a triangle should end with. Taken in
world axes, they bend a limb about the source's axes, wherever the target's limb points. This
module measures, at every vertex and triangle, the rotation that carries the source's rest
onto the target's rest, so that those quantities can be turned into the target's frames
(``R Q R^T`` for a gradient, ``R d`` for an offset).

The rotation is read at the scale of a limb, not of a triangle: the source-to-target gradient
of every triangle (Sumner and Popovic's, with the normal as fourth vertex) is averaged over a
neighbourhood by heat diffusion over the target's surface, and only then projected onto the
nearest rotation (its polar factor). Per triangle, two bodies of different build tilt their
triangles by tens of degrees where the pose is the same (a muscle, a breast, a knuckle); over
a limb's width those tilts average out and what remains is how the limb as a whole is turned.

Two bodies of different build also hold their limbs a few degrees apart when they stand in the
same pose (a heavier torso holds the arms further out). No transfer can tell that from a pose
from the two rest shapes alone; the world-axis transfer is exact when the poses match, so
rotations below a dead zone count as none and the turn is restored smoothly above it. Each
pair's dead zone starts where its builds' difference ends, a few times the turn most of its
surface shows (:func:`pair_dead_zone`; :data:`DEAD_ZONE_DEGREES` caps it): a limb held 12
degrees apart counts as turned on a body of the source's build, and partly as build on one
whose surface reads 5 degrees off. A target that keeps no turn of as much as the shipped
zone's start (:data:`DEAD_ZONE_DEGREES`) counts as standing in the source's pose, and gets the
plain world-axis transfer to the bit; so does every part of another target whose rotation
stays in its dead zone.

``docs/benchmarks.md`` ("Coordinate invariance") has the measurements behind the smoothing
length and the dead zone, and the other variants that were tried.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .deformation_gradient import GradientOperator, deformation_gradients
from .matrices_3x3 import polar_rotations, rotation_angles, scale_rotations, weighted_sum
from .mesh_geometry import triangle_normals
from .mesh_hierarchy import CoarseLevel
from .sparse_factorization import FactorizedSPD

# Heat-diffusion length, as a fraction of the square root of the mesh's area: on a human body
# about a limb's thickness.
SMOOTHING_LENGTH = 0.07
# Rotations (of the smoothed field) below the first angle are read as differences of build and
# dropped; above the second they are kept whole; between, the angle is scaled by a smoothstep.
# The most the dead zone starts at, and its width: a pair's own zone may start lower.
DEAD_ZONE_DEGREES = (10.0, 20.0)
# A pair's dead zone starts at this many times the turn its surface shows at the median (by
# area): two bodies that stand alike differ there by their builds alone (0.35 degrees between
# two MakeHuman bodies, 5.3 between another two), and a rig's turn stands out above it.
BUILD_TURN_SHARE = 1.5
# The lowest a pair's dead zone starts at: below it a turn is too small to tell from a build's.
DEAD_ZONE_FLOOR_DEGREES = 3.0
# A target that keeps no turn of DEAD_ZONE_DEGREES' start through the shipped zone counts as
# turned through its pair's own zone only where at least this share of its surface (by area)
# keeps that much: a limb held 12 degrees apart is a tenth of a body, what a build 5 degrees
# off keeps that high is a two-hundredth (MakeHuman's bodies 0 and 2 in one pose).
TURNED_AREA_SHARE = 0.02
# The fine diffusion is solved on the coarsest level with this many edges per diffusion length.
DIFFUSION_EDGES_PER_LENGTH = 8.0
# The probe for a target that is turned nowhere is read on the coarsest level with this many
# edges per diffusion length.
PROBE_EDGES_PER_LENGTH = 2.0
# Degrees the probe's field may read below the fine one's (a few at most: docs/benchmarks.md).
PROBE_MARGIN_DEGREES = 3.0


@dataclass(frozen=True)
class RotationField:
    """Rotations from the source's rest frames to the target's, after a global alignment.

    Attributes
    ----------
    vertex : (n, 3, 3) float array
        Rotation at every vertex (identity on loose vertices).
    triangle : (t, 3, 3) float array
        Rotation of every triangle (the polar factor of its corners' mean).
    vertex_turned, triangle_turned : bool arrays
        Which rotations are not the identity; everywhere else the world-axis transfer is used
        as it is.
    vertex_degrees : (n,) float array
        Angle of each vertex's rotation, in degrees (after the dead zone).
    length : float
        The diffusion length the field was read at, in the mesh's units.
    """

    vertex: np.ndarray
    triangle: np.ndarray
    vertex_turned: np.ndarray
    triangle_turned: np.ndarray
    vertex_degrees: np.ndarray
    length: float

    @property
    def any_turned(self) -> bool:
        return bool(self.triangle_turned.any() or self.vertex_turned.any())

    def turn_gradients(self, gradients: np.ndarray) -> np.ndarray:
        """``R Q R^T`` for (t, 3, 3) gradients ``Q`` taken in the aligned source's axes."""
        out = np.array(gradients, copy=True)
        t = self.triangle_turned
        if t.any():
            r = self.triangle[t]
            out[t] = r @ gradients[t] @ np.transpose(r, (0, 2, 1))
        return out

    def turn_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """``R d`` for (n, 3) offsets ``d`` taken in the aligned source's axes."""
        out = np.array(offsets, copy=True)
        v = self.vertex_turned
        if v.any():
            out[v] = np.einsum("vij,vj->vi", self.vertex[v], offsets[v])
        return out


def diffusion_length(
    gradient: GradientOperator, smoothing_length: float = SMOOTHING_LENGTH
) -> float:
    """The field's diffusion length on a mesh: ``smoothing_length`` times ``sqrt(area)``."""
    return smoothing_length * float(np.sqrt(gradient.area.sum()))


def largest_dropped_angle(dead_zone_degrees: tuple[float, float]) -> float:
    """The angle (radians) below which a turn keeps less than the dead zone's lower end: a
    target turned nowhere by more counts as unturned as a whole."""
    low, high = np.radians(dead_zone_degrees[0]), np.radians(dead_zone_degrees[1])
    below, above = low, max(high, low)
    for _ in range(60):  # bisection: the kept angle grows with the angle above the dead zone
        middle = 0.5 * (below + above)
        kept = middle * float(dead_zone_factor(np.array([middle]), dead_zone_degrees)[0])
        below, above = (middle, above) if kept < low else (below, middle)
    return below


def pair_dead_zone(
    rotations: np.ndarray, mass: np.ndarray, dead_zone_degrees: tuple[float, float]
) -> tuple[float, float]:
    """The dead zone of one pair: starting at :data:`BUILD_TURN_SHARE` times the area-median
    angle of ``rotations`` (weighted by ``mass``), within :data:`DEAD_ZONE_FLOOR_DEGREES` and
    ``dead_zone_degrees``'s start, as wide as ``dead_zone_degrees``."""
    low, high = dead_zone_degrees
    angles = np.degrees(rotation_angles(rotations))
    total = float(mass.sum())
    if total <= 0 or not len(angles):
        return low, high
    order = np.argsort(angles, kind="stable")
    middle = np.searchsorted(np.cumsum(mass[order]), 0.5 * total)
    median = float(angles[order[min(middle, len(order) - 1)]])
    start = min(max(BUILD_TURN_SHARE * median, DEAD_ZONE_FLOOR_DEGREES), low)
    return start, start + (high - low)


def dead_zone_factor(angle: np.ndarray, dead_zone_degrees: tuple[float, float]) -> np.ndarray:
    """Share of each angle that is kept: 0 below the dead zone, 1 above, a smoothstep between."""
    low, high = np.radians(dead_zone_degrees[0]), np.radians(dead_zone_degrees[1])
    if high <= low:
        return (angle > low).astype(np.float64)
    x = np.clip((angle - low) / (high - low), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def rest_rotation_field(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    triangles: np.ndarray,
    gradient: GradientOperator,
    laplacian: sp.spmatrix,
    *,
    smoothing_length: float = SMOOTHING_LENGTH,
    dead_zone_degrees: tuple[float, float] = DEAD_ZONE_DEGREES,
    hierarchy: list[CoarseLevel] = (),
) -> RotationField:
    """The smoothed rotation field from ``source_rest`` to ``target_rest``.

    Parameters
    ----------
    source_rest : (n, 3) float array
        The source's rest, already carried onto the target by a global alignment (so the
        field holds only what is turned part by part).
    target_rest : (n, 3) float array
    triangles : (t, 3) int array
    gradient : GradientOperator
        Of the target rest: its areas and which triangles are usable.
    laplacian : (n, n) sparse matrix
        The target's cotangent Laplacian (``gradient.laplacian()``).
    smoothing_length : float
        Diffusion length as a fraction of ``sqrt(area)``; 0 keeps each vertex's own mean.
    dead_zone_degrees : (low, high)
        The shipped dead zone (:func:`dead_zone_factor`): the most the pair's own zone starts
        at (:func:`pair_dead_zone`), its width, and the turn a target must keep through it,
        or through its own zone on :data:`TURNED_AREA_SHARE` of its surface, to count as
        turned at all.
    hierarchy : list of CoarseLevel, optional
        The target's mesh hierarchy: on a mesh fine enough that a coarse level still resolves
        the diffusion length (:func:`coarse_level`), the diffusion is solved in that
        level's space (its Galerkin projection), as good for a field that smooth and a
        fraction of the cost of factorising the fine mesh; and a coarser level that still
        resolves it tells cheaply when no part is turned at all (the unturned field is
        returned without the fine solve).
    """
    length = diffusion_length(gradient, smoothing_length)
    levels = list(hierarchy)
    # A target whose kept turn stays below this everywhere stands as the source does: the
    # most the dead zone starts at, whatever the pair's own zone (a part a heavier build holds
    # further out keeps a little of its turn, and that is not a pose).
    unturned = np.radians(dead_zone_degrees[0])
    # A target in the source's own pose (the common case) has no part turned by as much as
    # the dead zone: a coarse level that still resolves the diffusion length shows that for a
    # fraction of the fine solve's cost, and the fine solve is skipped.
    probe = coarse_level(levels, target_rest, length, PROBE_EDGES_PER_LENGTH)
    if probe is not None:
        vs, tri = levels[probe].vertices, levels[probe].triangles
        coarse_source, coarse_target = source_rest[vs], target_rest[vs]
        source_area = np.linalg.norm(triangle_normals(coarse_source, tri), axis=1)
        coarse_gradient = GradientOperator(
            coarse_target, tri, usable=source_area > 1e-12 * source_area.mean()
        )
        coarse_vertex, coarse_mass = smoothed_rotations(
            coarse_source, coarse_target, tri, coarse_gradient, coarse_gradient.laplacian(), length
        )
        zone = pair_dead_zone(coarse_vertex, coarse_mass, dead_zone_degrees)
        probe_base = bulk_rotation(coarse_vertex, coarse_mass, np.radians(zone[0]))
        margin = np.radians(PROBE_MARGIN_DEGREES)
        limit = largest_dropped_angle(dead_zone_degrees) - margin
        coarse_angle = rotation_angles(coarse_vertex)
        kept = dead_zone_factor(coarse_angle, zone) * coarse_angle
        if (
            probe_base is None
            and coarse_angle.max(initial=0.0) < limit
            and not _turned_area(kept, coarse_mass, unturned - margin)
        ):
            return unturned_field(len(target_rest), len(triangles), length)
    chosen = coarse_level(levels, target_rest, length, DIFFUSION_EDGES_PER_LENGTH)
    vertex, mass = smoothed_rotations(
        source_rest,
        target_rest,
        triangles,
        gradient,
        laplacian,
        length,
        space=None if chosen is None else prolongation_to(levels, chosen),
    )
    zone = pair_dead_zone(vertex, mass, dead_zone_degrees)
    base = bulk_rotation(vertex, mass, np.radians(zone[0]))
    if base is not None:
        vertex = vertex @ base.T
    angle = rotation_angles(vertex)
    keep = dead_zone_factor(angle, zone)
    shipped = dead_zone_factor(angle, dead_zone_degrees) * angle
    if (
        base is None
        and shipped.max(initial=0.0) < unturned
        and not _turned_area(keep * angle, mass, unturned)
    ):
        # Turned nowhere by as much as the dead zone's start, the target stands as the source
        # does: what turn there is, is its build.
        return unturned_field(len(target_rest), len(triangles), length)
    vertex_turned = keep > 0
    vertex = np.where(vertex_turned[:, None, None], scale_rotations(vertex, keep), np.eye(3))
    if base is not None:
        vertex = vertex @ base
        vertex_turned[:] = True
    triangle_turned = vertex_turned[triangles].any(axis=1) & gradient.valid
    triangle = np.broadcast_to(np.eye(3), (len(triangles), 3, 3)).copy()
    if triangle_turned.any():
        triangle[triangle_turned] = polar_rotations(vertex[triangles[triangle_turned]].sum(axis=1))
    degrees = np.degrees(keep * angle)
    return RotationField(vertex, triangle, vertex_turned, triangle_turned, degrees, length)


def _turned_area(kept: np.ndarray, mass: np.ndarray, at_least: float) -> bool:
    """Whether :data:`TURNED_AREA_SHARE` of the surface (``mass``) keeps a turn (``kept``,
    radians) of ``at_least``."""
    return float(mass[kept >= at_least].sum()) >= TURNED_AREA_SHARE * float(mass.sum())


def bulk_rotation(rotations: np.ndarray, mass: np.ndarray, within: float) -> np.ndarray | None:
    """The rotation that most of the surface shares, when the global fit is not it.

    The global similarity fit is a least-squares compromise: for a body it is the torso's
    frame, which most of the surface shares, but for a target whose larger part stands
    turned (a long limb bent at its root) it falls between the parts and leaves every part
    turned by a fraction, inside the dead zone or on its ramp. So when less than half of the
    surface (by area) lies within ``within`` radians of the fit, the vertex rotation that the
    largest area lies within ``within`` of is taken instead (its area-weighted mean over that
    area); the fit's frame otherwise (None).
    """
    total = float(mass.sum())
    if total <= 0 or mass[rotation_angles(rotations) < within].sum() >= 0.5 * total:
        return None
    # Candidates: vertices spread over the mesh in index order, enough for every large part.
    candidates = rotations[np.unique(np.linspace(0, len(rotations) - 1, 64).astype(int))]
    flat = rotations.reshape(-1, 9)
    # Angle between rotations A and B: trace(A^T B) = 1 + 2 cos(angle).
    agree = np.cos(within) * 2.0 + 1.0
    shared = np.einsum("nk,ck->nc", flat, candidates.reshape(-1, 9)) > agree
    best = int(np.argmax(np.einsum("n,nc->c", mass, shared.astype(np.float64))))
    members = shared[:, best]
    if mass[members].sum() < 0.5 * total:
        return None
    return polar_rotations(weighted_sum(mass[members], flat[members]).reshape(1, 3, 3))[0]


def corner_weights(
    triangles: np.ndarray, area: np.ndarray, n_vertices: int
) -> tuple[sp.csr_matrix, np.ndarray]:
    """(n, t) weights of each triangle at its corners, a third of its ``area`` each, and each
    vertex's mass (their row sums)."""
    t_all = len(triangles)
    weights = sp.csr_matrix(
        (np.repeat(area / 3.0, 3), (triangles.ravel(), np.repeat(np.arange(t_all), 3))),
        shape=(n_vertices, t_all),
    )
    return weights, np.asarray(weights.sum(axis=1)).ravel()


def vertex_means(weights: sp.csr_matrix, mass: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """(n, 9) area-weighted means at the vertices of (t, 3, 3) ``matrices`` (``weights`` and
    ``mass`` from :func:`corner_weights`); the identity where a vertex has no area."""
    has_area = mass > 0
    mean = np.zeros((len(mass), 9))
    weighted = weights @ matrices.reshape(len(matrices), 9)
    mean[has_area] = weighted[has_area] / mass[has_area, None]
    mean[~has_area] = np.eye(3).ravel()
    return mean


def diffusion_system(
    mass: np.ndarray, laplacian: sp.spmatrix, length: float
) -> tuple[sp.spmatrix, np.ndarray]:
    """Heat diffusion over ``length``: the matrix of ``(M + h^2 K) X = M X0`` and the lumped
    mass ``M`` (1 on vertices without area, which keep their value)."""
    lumped = mass + (mass <= 0)
    return sp.diags(lumped) + length**2 * laplacian, lumped


def smoothed_rotations(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    triangles: np.ndarray,
    gradient: GradientOperator,
    laplacian: sp.spmatrix,
    length: float,
    space: sp.spmatrix | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation at every vertex of the source-to-target gradients diffused over ``length``,
    and each vertex's lumped mass.

    The diffusion (:func:`diffusion_system`) is solved in the coarse ``space`` (a
    prolongation, by Galerkin projection) when one is given. Loose vertices keep the identity.
    """
    n = len(target_rest)
    q = deformation_gradients(source_rest, target_rest, triangles, gradient.valid)
    weights, mass = corner_weights(triangles, gradient.triangle_areas, n)
    mean = vertex_means(weights, mass, q)
    has_area = mass > 0
    if length > 0 and has_area.any():
        system, lumped = diffusion_system(mass, laplacian, length)
        rhs = lumped[:, None] * mean
        if space is None:
            mean = FactorizedSPD(system).solve(rhs)
        else:
            mean = space @ FactorizedSPD(space.T @ system @ space).solve(space.T @ rhs)
    vertex = polar_rotations(mean.reshape(n, 3, 3))
    vertex[~has_area] = np.eye(3)
    return vertex, mass


def unturned_field(n_vertices: int, n_triangles: int, length: float) -> RotationField:
    """The field of a target no part of which is turned: the world-axis transfer everywhere."""
    return RotationField(
        np.broadcast_to(np.eye(3), (n_vertices, 3, 3)).copy(),
        np.broadcast_to(np.eye(3), (n_triangles, 3, 3)).copy(),
        np.zeros(n_vertices, dtype=bool),
        np.zeros(n_triangles, dtype=bool),
        np.zeros(n_vertices),
        length,
    )


def coarse_level(
    levels: list[CoarseLevel], positions: np.ndarray, length: float, edges_per_length: float
) -> int | None:
    """Index of the coarsest level of a mesh hierarchy whose edges are still at most
    ``length / edges_per_length`` long (None if no coarse level is that fine).

    A diffusion over ``length`` resolved by that many edges loses nothing worth keeping on
    that level, and solving there costs a fraction of a factorisation of a large mesh.
    """
    chosen = None
    for index, level in enumerate(levels):
        corners = positions[level.vertices][level.triangles]
        if not len(corners):
            break
        edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
        if float(edges.mean()) * edges_per_length > length:
            break
        chosen = index
    return chosen


def prolongation_to(levels: list[CoarseLevel], index: int) -> sp.csr_matrix:
    """Prolongation from level ``index`` of a hierarchy to the fine mesh."""
    chain = levels[0].prolongation
    for level in levels[1 : index + 1]:
        chain = chain @ level.prolongation
    return sp.csr_matrix(chain)
