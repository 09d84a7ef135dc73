# SPDX-License-Identifier: GPL-3.0-or-later
"""Where the deformation-gradient transfer is ambiguous, and the springs decide instead.

The gradient transfer copies each source triangle's deformation gradient ``Q`` onto the target
in a frame: the target's own frames of :mod:`solver.local_frames`, read at the scale of a limb.
Per triangle, two bodies of different build tilt their skin by tens of degrees against that
frame. Where the copied gradient is nearly the identity, or a rotation shared by the whole
part, or a stretch of the same amount in every direction, the tilt does not matter. Where it
stretches strongly along one direction or turns a small patch far (an eyelid's skin unfolding
over the eye), the same gradient taken in the triangle's own frame is another gradient: the
transfer is ambiguous there, and an answer made of those gradients folds or overshoots.

A stretch ratio has no frame. So the equilibrium of the springs (eq. 1 and 2 of the seed) is
solved where the gradients are ambiguous, with a margin around, and the gradient transfer is
kept as it is everywhere else; inside that region the gradient term still holds what is not
ambiguous. :func:`gradient_ambiguity` measures each triangle, :func:`equilibrium_region` picks
the region and the gradient term's weight on each of its triangles. The thresholds were
chosen by measurement (``bench/energy_ablations.py``; docs/benchmarks.md, "Where the springs
act").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .deformation_gradient import GradientOperator
from .mesh_geometry import cross, triangle_edges
from .mesh_topology import PolygonMesh, all_corners

# A triangle whose transferred gradient changes by more than this (Frobenius norm) when taken
# in the triangle's own frame seeds a region where the springs decide.
AMBIGUITY_SEED = 1.5
# Between these ambiguities the gradient term's weight falls (a smoothstep) from
# TRUSTED_WEIGHT to the regularisation weight.
AMBIGUITY_RAMP = (0.3, 1.0)
# Rings of vertices around the seeds that the springs solve too: room for the fold to settle.
REGION_RINGS = 4
# The gradient term's weight, in units of the springs' own stretching stiffness, on triangles
# of a region whose gradient is not ambiguous: as stiff as the springs, so that the region's
# edge follows the gradient transfer around it.
TRUSTED_WEIGHT = 8.0


def own_rotations(
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    usable: np.ndarray,
    triangles: np.ndarray,
    frame_rotations: np.ndarray,
    frames_turned: np.ndarray | None = None,
) -> np.ndarray:
    """(t, 3, 3) rotation of each triangle from the source rest to the target rest, relative
    to the frame its gradient is taken in (the identity on triangles not ``usable``).

    The rotation is the polar factor of the triangle's rest-to-rest deformation gradient
    (Sumner and Popovic's, with the normal as a fourth vertex), found in closed form: that
    gradient maps the source triangle's plane onto the target's and normal onto normal, so its
    polar factor is the turn of normal onto normal after the polar factor of the 2x2 map
    between the two planes, ``M + det(M) M^-T`` normalised.

    Parameters
    ----------
    source_rest : (n, 3) float array
        The source rest, turned by the global alignment.
    target_rest : (n, 3) float array
    usable : (t,) bool array
        The triangles the target's gradient operator can use.
    triangles : (t, 3) int array
    frame_rotations : (t, 3, 3) float array
        The rotation of each triangle's frame (:attr:`~solver.local_frames.RotationField.triangle`).
    frames_turned : (t,) bool array, optional
        Which frames are not the identity (all, when not given).
    """
    out = np.broadcast_to(np.eye(3), (len(triangles), 3, 3)).copy()
    rows = np.flatnonzero(usable)
    if len(rows):
        frames = []
        for positions in (source_rest, target_rest):
            e1, e2 = triangle_edges(positions, triangles[rows])
            length = np.sqrt(np.einsum("ij,ij->i", e1, e1))
            u = e1 / length[:, None]
            n = cross(e1, e2)
            n /= np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
            v = cross(n, u)
            # The edges in the plane's own coordinates: (|e1|, 0) and (e2.u, e2.v).
            frames.append(
                (u, v, n, length, np.einsum("ij,ij->i", e2, u), np.einsum("ij,ij->i", e2, v))
            )
        (su, sv, sn, a, bx, by), (tu, tv, tn, ta, tbx, tby) = frames
        # M maps (a, 0) to (ta, 0) and (bx, by) to (tbx, tby); its rotation part is the turn
        # by the angle of (m00 + m11, m10 - m01), with m10 = 0.
        c = ta / a + tby / by
        s = -(tbx - ta * bx / a) / by
        norm = np.hypot(c, s)
        c, s = c / norm, s / norm

        # R = c (tu su^T + tv sv^T) + s (tv su^T - tu sv^T) + tn sn^T.
        def outer(x, y):
            return x[:, :, None] * y[:, None, :]

        out[rows] = (
            c[:, None, None] * (outer(tu, su) + outer(tv, sv))
            + s[:, None, None] * (outer(tv, su) - outer(tu, sv))
            + outer(tn, sn)
        )
    if frames_turned is None:
        return out @ np.transpose(frame_rotations, (0, 2, 1))
    out[frames_turned] = out[frames_turned] @ np.transpose(
        frame_rotations[frames_turned], (0, 2, 1)
    )
    return out


def gradient_ambiguity(jacobians: np.ndarray, own: np.ndarray) -> np.ndarray:
    """(t,) ``|R J R^T - J|`` (Frobenius): how much each transferred gradient ``J`` changes when
    taken in its triangle's own frame ``R`` (:func:`own_rotations`) instead of the shared
    one. Invariant under a rotation of the whole target.

    For a rotation ``R`` that is ``|R J - J R|``, summed entry by entry here without forming
    either product (a third of the time of two batched products).
    """
    r = own.reshape(-1, 9)
    j = jacobians.reshape(-1, 9)
    total = np.zeros(len(own))
    for i in range(3):
        for k in range(3):
            entry = (
                r[:, 3 * i] * j[:, k]
                + r[:, 3 * i + 1] * j[:, 3 + k]
                + r[:, 3 * i + 2] * j[:, 6 + k]
                - j[:, 3 * i] * r[:, k]
                - j[:, 3 * i + 1] * r[:, 3 + k]
                - j[:, 3 * i + 2] * r[:, 6 + k]
            )
            total += entry * entry
    return np.sqrt(total)


def may_be_ambiguous(jacobians: np.ndarray) -> np.ndarray:
    """(t,) Whether a gradient can reach the ramp at all, whatever its triangle's own rotation.

    ``R J R^T - J = (R - I)(J - I) - (J - I)(R - I)`` times ``R^T``, and ``|R - I| <= 2`` in
    the spectral norm, so the ambiguity is at most ``4 |J - I|``: a gradient closer than a
    quarter of the ramp's start to the identity (most of a body under an expression) needs no
    own rotation.
    """
    deviation = jacobians - np.eye(3)
    return np.einsum("tij,tij->t", deviation, deviation) >= (AMBIGUITY_RAMP[0] / 4.0) ** 2


@dataclass(frozen=True)
class EquilibriumRegion:
    """The vertices the springs solve and the gradient term's weight on each triangle.

    Attributes
    ----------
    free : (n,) bool array
        The unknowns of the equilibrium; every other vertex stays where the gradient transfer
        put it.
    weights : (t_valid,) float array
        Per usable triangle (``GradientOperator.triangle_index``), the gradient term's weight
        in units of the springs' stretching stiffness.
    seeds : int
        Triangles whose ambiguity passed :data:`AMBIGUITY_SEED`.
    """

    free: np.ndarray
    weights: np.ndarray
    seeds: int

    @property
    def n_free(self) -> int:
        return int(np.count_nonzero(self.free))


def equilibrium_region(
    mesh: PolygonMesh,
    gradient: GradientOperator,
    ambiguity: np.ndarray,
    held: np.ndarray,
    regularization: float,
) -> EquilibriumRegion:
    """The region around the ambiguous triangles (:data:`AMBIGUITY_SEED`, grown by
    :data:`REGION_RINGS`), without the ``held`` vertices, and the gradient term's weight on
    each triangle: ``regularization`` where the gradient is ambiguous, :data:`TRUSTED_WEIGHT`
    where it is not (a smoothstep over :data:`AMBIGUITY_RAMP` between), the trusted weight on
    every triangle that reaches outside the region."""
    triangles = mesh.triangles
    seeds = (ambiguity > AMBIGUITY_SEED) & gradient.valid
    region = np.zeros(mesh.n_vertices, dtype=bool)
    region[triangles[seeds].ravel()] = True
    if region.any():
        region = mesh.grow(region, REGION_RINGS)
    low, high = AMBIGUITY_RAMP
    x = np.clip((ambiguity - low) / (high - low), 0.0, 1.0)
    share = x * x * (3.0 - 2.0 * x)  # of the ambiguous weight
    share = np.where(all_corners(region, triangles), share, 0.0)[gradient.triangle_index]
    weights = TRUSTED_WEIGHT * (1.0 - share) + regularization * share
    return EquilibriumRegion(region & ~held, weights, int(np.count_nonzero(seeds)))


def whole_region(
    gradient: GradientOperator, held: np.ndarray, regularization: float
) -> EquilibriumRegion:
    """Every vertex not ``held`` free, one gradient weight everywhere: the seed's equilibrium
    over the whole mesh (``equilibrium="everywhere"``)."""
    weights = np.full(len(gradient.triangle_index), regularization)
    return EquilibriumRegion(~held, weights, 0)
