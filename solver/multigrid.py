# SPDX-License-Identifier: GPL-3.0-or-later
"""Geometric multigrid over the mesh hierarchy: a symmetric V-cycle for SPD mesh matrices.

The coarse matrices are Galerkin products ``P^T A P`` with the hierarchy's prolongations, so a
coarse level sees exactly the fine energy restricted to the coarse space: the error of the
current state is estimated and diffused on the coarse grid, then interpolated back (the
seed's description). Smoothing is Chebyshev-accelerated Jacobi (a polynomial in ``D^-1 A``,
so pre- and post-smoothing are A-self-adjoint and the V-cycle is symmetric, as conjugate
gradients and L-BFGS need). The coarsest level is factorised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh_hierarchy import CoarseLevel
from .sparse_factorization import FactorizedSPD


@dataclass
class _Level:
    matrix: sp.csr_matrix
    inverse_diagonal: np.ndarray
    prolongation: sp.csr_matrix | None  # to this level from the next coarser one
    restriction: sp.csr_matrix | None
    bounds: tuple[float, float]


def restricted_prolongations(levels: list[CoarseLevel], free: np.ndarray) -> list[sp.csr_matrix]:
    """Prolongations between the free vertices of every level.

    Fixed vertices take no correction, so their rows go; so do the columns of coarse vertices
    that are fixed themselves. Each kept column then holds its own vertex's identity row, so
    the prolongation has full column rank: keeping every column that still reached a free
    vertex once made coarse matrices exactly singular (two fixed coarse vertices reaching
    the free region through the same single vertex give parallel columns; ICT face).
    Returns the matrices, finest first.
    """
    out = []
    rows = np.flatnonzero(free)
    for level in levels:
        finer_free = np.zeros(level.prolongation.shape[0], dtype=bool)
        finer_free[rows] = True
        usable = np.flatnonzero(finer_free[level.kept])
        out.append(level.prolongation.tocsr()[rows][:, usable].tocsr())
        rows = usable
    return out


def _spectral_bound(a: sp.csr_matrix, inverse_diagonal: np.ndarray) -> float:
    """An upper bound of the largest eigenvalue of ``D^-1 A`` (Gershgorin's row sums).

    A power-iteration estimate can fall short when the top eigenvector is local (a boosted
    region of the inversion repair); then the Chebyshev smoother amplifies it, the V-cycle
    stops being positive definite and the line search stalls. The bound cannot fall short.
    """
    row_sums = np.asarray(abs(a).sum(axis=1)).ravel()
    return float(np.max(row_sums * inverse_diagonal))


class MultigridPreconditioner:
    """Symmetric V-cycle approximating ``A^-1``.

    Parameters
    ----------
    matrix : (f, f) sparse SPD matrix
    prolongations : list of sparse matrices
        ``P_l`` from level ``l + 1`` to level ``l`` (finest first), as from
        :func:`restricted_prolongations`.
    degree : int
        Chebyshev smoothing steps before and after each coarse correction.
    smooth : bool
        Smooth each prolongation once with damped Jacobi on its level's matrix (as smoothed
        aggregation does): the plain inverse-distance one reproduces linear fields poorly;
        smoothing cut conjugate-gradient iterations from 26 to 16 on a 35k-vertex Laplacian.
    """

    def __init__(
        self,
        matrix: sp.spmatrix,
        prolongations: list[sp.csr_matrix],
        degree: int = 2,
        smooth: bool = True,
    ) -> None:
        self.degree = degree
        self.levels: list[_Level] = []
        a = sp.csr_matrix(matrix)
        for p in prolongations:
            inv_d = 1.0 / a.diagonal()
            high = _spectral_bound(a, inv_d)
            if smooth:
                p = sp.csr_matrix(p - sp.diags(inv_d * (4.0 / 3.0) / high) @ (a @ p))
            self.levels.append(_Level(a, inv_d, p, p.T.tocsr(), (high / 30.0, high)))
            a = sp.csr_matrix(p.T @ a @ p)
        self.coarse = FactorizedSPD(a.tocsc())
        self.sizes = [lv.matrix.shape[0] for lv in self.levels] + [a.shape[0]]

    def __call__(self, rhs: np.ndarray) -> np.ndarray:
        return self._cycle(0, rhs)

    def _cycle(self, index: int, b: np.ndarray) -> np.ndarray:
        if index == len(self.levels):
            return self.coarse.solve(b)
        level = self.levels[index]
        x = self._smooth(level, b, None)
        residual = b - level.matrix @ x
        x = x + level.prolongation @ self._cycle(index + 1, level.restriction @ residual)
        return self._smooth(level, b, x)

    def _smooth(self, level: _Level, b: np.ndarray, x: np.ndarray | None) -> np.ndarray:
        """Chebyshev iteration on ``A x = b`` with Jacobi, for eigenvalues in ``bounds``."""
        low, high = level.bounds
        theta, delta = 0.5 * (high + low), 0.5 * (high - low)
        sigma = theta / delta
        rho = 1.0 / sigma
        inv_d = level.inverse_diagonal[:, None] if b.ndim == 2 else level.inverse_diagonal
        if x is None:
            x = np.zeros_like(b)
            r = b.copy()
        else:
            x = x.copy()
            r = b - level.matrix @ x
        d = inv_d * r / theta
        for _ in range(self.degree):
            x += d
            r -= level.matrix @ d
            rho_next = 1.0 / (2.0 * sigma - rho)
            d = rho_next * rho * d + (2.0 * rho_next / delta) * (inv_d * r)
            rho = rho_next
        return x


def conjugate_gradients(
    matrix: sp.spmatrix,
    rhs: np.ndarray,
    preconditioner,
    x0: np.ndarray | None = None,
    relative_tolerance: float = 1e-8,
    max_iterations: int = 200,
) -> tuple[np.ndarray, int]:
    """Preconditioned CG for several right sides at once (columns of ``rhs``, solved jointly)."""
    x = np.zeros_like(rhs) if x0 is None else np.array(x0, dtype=np.float64)
    r = rhs - matrix @ x
    target = relative_tolerance * max(float(np.sqrt(np.einsum("ij,ij->", rhs, rhs))), 1e-300)
    z = preconditioner(r)
    p = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    for k in range(max_iterations):
        if float(np.sqrt(np.einsum("ij,ij->", r, r))) <= target:
            return x, k
        ap = matrix @ p
        alpha = rz / np.maximum(np.einsum("ij,ij->j", p, ap), 1e-300)
        x += alpha * p
        r -= alpha * ap
        z = preconditioner(r)
        rz_next = np.einsum("ij,ij->j", r, z)
        p = z + (rz_next / np.maximum(rz, 1e-300)) * p
        rz = rz_next
    return x, max_iterations
