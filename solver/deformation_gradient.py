# SPDX-License-Identifier: GPL-3.0-or-later
"""Deformation-gradient transfer (Sumner and Popovic 2004) for meshes with one topology.

Each source triangle's deformation gradient ``Q_t`` (3x3, with the normal as a fourth vertex so
that it is defined for a flat triangle) is copied onto the matching target triangle, and the
target positions whose per-triangle gradients match those ``Q_t`` best in least squares are
solved for. With shared connectivity this is a Poisson problem (Botsch, Sumner, Pauly and Gross
2006): ``K X = G^T A D`` where ``G`` is the target's per-triangle gradient operator, ``A`` the
triangle areas, ``K = G^T A G`` the cotangent Laplacian, which is factorised once per target
(and per set of fixed vertices), so each further pose costs one back-substitution.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .matrices_3x3 import inverse_3x3, rotation_axis_matrices
from .mesh_geometry import cross, triangle_edges
from .mesh_topology import any_corner
from .multigrid import MultigridPreconditioner, conjugate_gradients
from .sparse_factorization import FactorizedSPD
from .spring_energy import TriangleBlocks


def triangle_frames(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t, 3, 3) matrices ``[e1, e2, n]`` (as columns) with ``n = e1 x e2 / sqrt|e1 x e2|``."""
    e1, e2 = triangle_edges(positions, triangles)
    n = cross(e1, e2)  # triangle_normals, from the edges the frame needs anyway
    scale = np.sqrt(np.maximum(np.linalg.norm(n, axis=1), 1e-300))
    return np.stack([e1, e2, n / scale[:, None]], axis=2)


def deformation_gradients(
    rest: np.ndarray,
    deformed: np.ndarray,
    triangles: np.ndarray,
    valid: np.ndarray,
    rest_inverses: np.ndarray | None = None,
) -> np.ndarray:
    """(t, 3, 3) source deformation gradients; identity on triangles not ``valid``.

    ``rest_inverses`` (t, 3, 3), the inverses of the rest's :func:`triangle_frames`, saves
    their cost when many shapes of one rest are measured; then the gradients are found only on
    triangles a vertex of which moves, the others keeping the identity exactly.
    """
    q = np.broadcast_to(np.eye(3), (len(triangles), 3, 3)).copy()
    if rest_inverses is not None:
        moved = (rest != deformed).any(axis=1)
        rows = np.flatnonzero(valid & any_corner(moved, triangles))
        q[rows] = triangle_frames(deformed, triangles[rows]) @ rest_inverses[rows]
        return q
    if valid.any():
        f_rest = triangle_frames(rest, triangles[valid])
        f_def = triangle_frames(deformed, triangles[valid])
        q[valid] = f_def @ inverse_3x3(f_rest)
    return q


class GradientPowers:
    """``Q**p`` for any power ``p`` from one polar decomposition ``Q = R S`` of (t, 3, 3) ``q``:
    rotate by ``p`` times the angle of ``R``, stretch by ``S**p``. Interpolates (0 < p < 1)
    and extrapolates (p > 1). The decomposition is the costly part (a good share of a
    ratio-slider move: bench/bench_ratio_slider.py); each further power is cheap.
    """

    def __init__(self, q: np.ndarray) -> None:
        self.q = q
        u, sigma, vt = np.linalg.svd(q)
        reflect = np.linalg.det(u @ vt) < 0
        u[reflect, :, 2] *= -1.0
        sigma[reflect, 2] *= -1.0
        self.rotation = u @ vt
        self.sigma = np.where(sigma > 1e-12, sigma, 1e-12)  # inverted triangles: stay finite
        # What every power reuses (each slider move asks for one): the stretch's principal
        # directions as projectors, and the rotation's angle with the cross-product matrix of
        # its axis and that matrix's square (Rodrigues: R^p = I + sin(p a) K + (1 - cos(p a)) K^2).
        self.projectors = vt[:, :, :, None] * vt[:, :, None, :]  # (t, 3 directions, 3, 3)
        self.angle, self.axis_matrix = rotation_axis_matrices(self.rotation)
        self.axis_square = self.axis_matrix @ self.axis_matrix

    def __call__(self, power: float) -> np.ndarray:
        if power == 1.0:
            return self.q
        stretch = np.einsum("tj,tjik->tik", self.sigma**power, self.projectors)
        theta = power * self.angle
        rotation = (
            np.eye(3)
            + np.sin(theta)[:, None, None] * self.axis_matrix
            + (1.0 - np.cos(theta))[:, None, None] * self.axis_square
        )
        return rotation @ stretch


class GradientOperator:
    """Per-triangle gradient operator ``G`` (3t x n) and areas of a target mesh.

    Triangles whose area is zero (to round-off), or that ``usable`` rules out, are left out
    and counted in ``n_degenerate``.
    """

    def __init__(
        self, positions: np.ndarray, triangles: np.ndarray, usable: np.ndarray | None = None
    ) -> None:
        e1, e2 = triangle_edges(positions, triangles)
        normals = cross(e1, e2)  # triangle_normals, from the edges the scale needs anyway
        double_area = np.linalg.norm(normals, axis=1)
        scale = np.sqrt(np.mean(np.einsum("ij,ij->i", e1, e1))) if len(e1) else 1.0
        self.valid = double_area > 1e-12 * scale**2
        if usable is not None:
            self.valid &= usable
        self.n_degenerate = int(np.count_nonzero(~self.valid))
        t = np.flatnonzero(self.valid)
        tri = triangles[t]
        normal = normals[t] / double_area[t, None]
        corners = positions[tri]
        rows, cols, vals = [], [], []
        # (t_valid, corner, axis): the gradient of each corner's hat function, the blocks of
        # ``matrix`` per triangle (what a Laplacian or divergence over a few triangles is
        # assembled from without slicing the matrix).
        self.hat_gradients = np.empty((len(t), 3, 3))
        for k in range(3):
            # Gradient of the hat function of corner k: n x (opposite edge) / (2 area).
            opposite = corners[:, (k + 2) % 3] - corners[:, (k + 1) % 3]
            grad = cross(normal, opposite) / double_area[t, None]
            self.hat_gradients[:, k] = grad
            for axis in range(3):
                rows.append(3 * np.arange(len(t)) + axis)
                cols.append(tri[:, k])
                vals.append(grad[:, axis])
        self.corners = tri
        self.matrix = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(3 * len(t), len(positions)),
        )
        self.area = 0.5 * double_area[t]
        # Every triangle's area, 0 for those left out (per-triangle arrays of the whole mesh).
        self.triangle_areas = np.where(self.valid, 0.5 * double_area, 0.0)
        self.tangent_projector = np.eye(3) - normal[:, :, None] * normal[:, None, :]
        self.triangle_index = t

    def laplacian(self, weights: np.ndarray | None = None) -> sp.csr_matrix:
        """Cotangent Laplacian ``G^T A G`` (positive semidefinite); ``weights`` (per valid
        triangle) scale each triangle's area."""
        area = self.area if weights is None else self.area * weights
        return (self.matrix.T @ sp.diags(np.repeat(area, 3)) @ self.matrix).tocsr()

    def laplacian_blocks(self, weights: np.ndarray, rows: np.ndarray) -> TriangleBlocks:
        """The terms of :meth:`laplacian` of the valid triangles ``rows``, one 3x3 block per
        triangle (``A w G_t^T G_t``), for a solve over a few of them."""
        g = self.hat_gradients[rows]
        area = (self.area * weights)[rows]
        return TriangleBlocks(
            area[:, None, None] * np.einsum("tka,tla->tkl", g, g), self.corners[rows]
        )

    def divergence(
        self,
        target_jacobians: np.ndarray,
        weights: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Right side ``G^T A D`` for per-triangle target Jacobians ``J_t`` (t_valid, 3, 3).

        Row ``k`` of ``J_t`` is the wanted gradient of coordinate ``k``, kept in the plane;
        ``weights`` and ``rows`` as for :meth:`laplacian_blocks`, and with ``rows`` the
        Jacobians may be given for those rows only (``(len(rows), 3, 3)``: a solve over a few
        triangles need not gather the rest). Each corner gets its hat gradient against the
        wanted gradients; the hat gradients lie in the triangle's plane, so projecting the
        wanted gradients onto it first changes nothing.
        """
        if rows is None:
            area = self.area if weights is None else self.area * weights
            wanted = np.transpose(target_jacobians, (0, 2, 1)) * area[:, None, None]
            return self.matrix.T @ wanted.reshape(-1, 3)
        area = self.area[rows] if weights is None else self.area[rows] * weights[rows]
        jac = target_jacobians if len(target_jacobians) == len(rows) else target_jacobians[rows]
        g, corners = self.hat_gradients[rows], self.corners[rows]
        per_corner = (g @ np.transpose(jac, (0, 2, 1))) * area[:, None, None]
        n = self.matrix.shape[1]
        flat = per_corner.reshape(-1, 3)
        where = corners.ravel()
        return np.stack(
            [np.bincount(where, weights=flat[:, c], minlength=n) for c in range(3)], axis=1
        )


class DeformationGradientSolver:
    """Prefactored deformation-gradient transfer onto one target.

    Parameters
    ----------
    operator : GradientOperator
        Of the target reference.
    fixed : (n,) bool array
        Vertices held at given positions. Parts with none are held by a pull of 1e-8 of the
        mean stiffness towards ``guide`` in :meth:`solve`: it fixes their free translation
        without measurably moving anything else.
    multigrid : list of sparse matrices, optional
        Solve with conjugate gradients preconditioned by a multigrid V-cycle over these
        (restricted) prolongations instead of factorising: cheaper for one or two solves on
        large meshes, slower per solve.
    laplacian : sparse matrix, optional
        ``operator.laplacian()``, when the caller has it already (a target's every set of
        fixed vertices slices the same one).
    """

    def __init__(
        self,
        operator: GradientOperator,
        fixed: np.ndarray,
        multigrid: list | None = None,
        laplacian: sp.spmatrix | None = None,
    ) -> None:
        self.operator = operator
        lap = (operator.laplacian() if laplacian is None else laplacian).tocsr()
        self.fixed = np.asarray(fixed, dtype=bool)
        self.free = np.flatnonzero(~self.fixed)
        self.held = np.flatnonzero(self.fixed)
        rows = lap[self.free]
        lap_ff = rows[:, self.free]
        self.coupling = rows[:, self.held]
        diag = lap_ff.diagonal()
        pull = np.full(len(self.free), 1e-8 * float(diag.mean()) if len(diag) else 0.0)
        pull[diag <= 0] = 1.0  # vertices on no usable triangle just go to the guide
        self.guide_pull = pull
        self.matrix = sp.csr_matrix(lap_ff + sp.diags(pull))
        if multigrid is None:
            self.factor = FactorizedSPD(self.matrix)
            self.multigrid = None
        else:
            self.factor = None
            self.multigrid = MultigridPreconditioner(self.matrix, multigrid)

    def solve(
        self,
        jacobians: np.ndarray,
        fixed_positions: np.ndarray,
        guide: np.ndarray,
        relative_tolerance: float = 1e-8,
    ) -> np.ndarray:
        """Positions whose triangle gradients best match ``jacobians`` (t, 3, 3).

        ``fixed_positions`` (n, 3) gives the fixed vertices; ``guide``
        (n, 3) is what parts with nothing fixed are weakly pulled to (and, with multigrid, the
        starting state of the iteration, which stops at ``relative_tolerance``).
        """
        op = self.operator
        rhs = op.divergence(jacobians[op.triangle_index])[self.free]
        if len(self.held):
            rhs -= self.coupling @ fixed_positions[self.held]
        rhs += self.guide_pull[:, None] * guide[self.free]
        out = np.array(fixed_positions, dtype=np.float64, copy=True)
        if self.factor is not None:
            out[self.free] = self.factor.solve(rhs)
        else:
            out[self.free], _ = conjugate_gradients(
                self.matrix,
                rhs,
                self.multigrid,
                x0=guide[self.free],
                relative_tolerance=relative_tolerance,
            )
        return out
