# SPDX-License-Identifier: GPL-3.0-or-later
"""Energy of a spring network over its free vertices, with gradient, Hessian and Laplacian.

``E(x) = 1/2 sum_s k_s (|x_i - x_j| - r_s)^2``: its gradient is minus the force of eq. 2 of the
seed, so an equilibrium is a stationary point of ``E``. Vertices are split into free ones (the
unknowns ``y``, shape ``(f, 3)``) and fixed ones whose positions are constants. What depends
only on that split (incidence matrices, the fixed ends) lives in :class:`FreeLayout`, built once
per set of fixed vertices; a :class:`SpringEnergy` adds one shape's rest lengths to it.

An optional term joins the springs: a quadratic ``1/2 tr(x^T Q x) - tr(c^T x)``, the
deformation-gradient regulariser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

_TINY = 1e-300


def _weighted_square_sum(weights: np.ndarray, values: np.ndarray) -> float:
    """``sum w v^2`` without BLAS: a BLAS dot product of long vectors runs on several threads
    in OpenBLAS, which takes a second core from any other solve running meanwhile (and adds in
    an order that depends on the machine's cores), for no gain on vectors this size."""
    return float(np.einsum("i,i,i->", weights, values, values))


@dataclass(frozen=True)
class TriangleBlocks:
    """A quadratic term ``1/2 tr(x^T Q x)`` given as one symmetric 3x3 block per triangle
    (``blocks[t, k, l]`` couples corners ``corners[t, k]`` and ``corners[t, l]``): a weighted
    cotangent Laplacian over some triangles, assembled only where a solve's unknowns are."""

    blocks: np.ndarray  # (r, 3, 3)
    corners: np.ndarray  # (r, 3) vertex indices


class FreeLayout:
    """Springs seen from a set of free vertices.

    Parameters
    ----------
    pairs : (s, 2) int array
        Spring end points, as indices of all ``n`` vertices.
    free : (n,) bool array
        Which vertices are unknowns.
    fixed_positions : (n, 3) float array
        Positions of the fixed vertices (rows of free vertices are ignored).
    quadratic : TriangleBlocks, optional
        ``Q`` of the quadratic term, over all vertices.
    """

    def __init__(
        self,
        pairs: np.ndarray,
        free: np.ndarray,
        fixed_positions: np.ndarray,
        quadratic: TriangleBlocks | None = None,
    ) -> None:
        free = np.asarray(free, dtype=bool)
        n = len(free)
        self.free = free
        self.free_index = np.flatnonzero(free)
        column = np.full(n, -1, dtype=np.int64)
        column[self.free_index] = np.arange(len(self.free_index))
        self.column = column
        a, b = pairs[:, 0], pairs[:, 1]
        self.spring_index = np.flatnonzero(free[a] | free[b])  # others are constant
        a, b = a[self.spring_index], b[self.spring_index]
        s, nf = len(a), len(self.free_index)
        rows, cols, vals = [], [], []
        for end, sign in ((a, 1.0), (b, -1.0)):
            f = free[end]
            rows.append(np.flatnonzero(f))
            cols.append(column[end[f]])
            vals.append(np.full(int(f.sum()), sign))
        # SciPy's own constructor, not a canonical build by hand: the same matrix built that
        # way kept a Ratio slider's worker from letting the UI thread run (docs/benchmarks.md,
        # "What the springs cost").
        self.incidence = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(s, nf)
        )
        self.incidence_t = self.incidence.T.tocsr()
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        self.fixed_positions = fixed
        self.offset = np.where(~free[a, None], fixed[a], 0.0) - np.where(
            ~free[b, None], fixed[b], 0.0
        )
        self.end_columns = (column[a], column[b])
        self.n_free = nf
        self._set_quadratic(quadratic)

    def _set_quadratic(self, quadratic: TriangleBlocks | None) -> None:
        """The free block ``Q_ff`` of the quadratic and ``Q_fx x_fixed``, the constant the
        fixed vertices add to the free rows of ``Q x``."""
        if quadratic is None:
            self.quad = None
            self.quad_fixed = None
            return
        column = self.column
        cols = column[quadratic.corners]  # (r, 3), -1 for fixed corners
        k_cols = np.repeat(cols, 3, axis=1).ravel()
        l_cols = np.tile(cols, (1, 3)).ravel()
        values = quadratic.blocks.ravel()
        both = (k_cols >= 0) & (l_cols >= 0)
        nf = self.n_free
        self.quad = sp.csr_matrix((values[both], (k_cols[both], l_cols[both])), shape=(nf, nf))
        to_fixed = (k_cols >= 0) & (l_cols < 0)
        l_vertices = np.tile(quadratic.corners, (1, 3)).ravel()[to_fixed]
        contribution = values[to_fixed, None] * self.fixed_positions[l_vertices]
        self.quad_fixed = np.stack(
            [
                np.bincount(k_cols[to_fixed], weights=contribution[:, c], minlength=nf)
                for c in range(3)
            ],
            axis=1,
        )

    def with_quadratic(self, quadratic: TriangleBlocks | None) -> FreeLayout:
        """This layout (the same springs, free vertices and fixed positions) with another
        quadratic term: what a re-weighted gradient term needs, without rebuilding the rest."""
        other = object.__new__(FreeLayout)
        other.__dict__.update(self.__dict__)
        other._set_quadratic(quadratic)
        return other

    def laplacian(
        self, weights: np.ndarray, quad_weight: float = 0.0, diagonal_shift: float = 0.0
    ) -> sp.csc_matrix:
        """(f, f) ``D^T diag(w) D`` (+ ``quad_weight * Q``) over kept springs, with
        ``diagonal_shift`` times its diagonal's mean added to the diagonal.

        ``weights`` are per kept spring; zero weights are left out of the pattern entirely, so
        they add no fill-in when the matrix is factorised. The terms are gathered and summed
        in one pass.
        """
        w = np.asarray(weights, dtype=np.float64)
        used = w != 0
        ca, cb = self.end_columns[0][used], self.end_columns[1][used]
        w = w[used]
        free_a, free_b = ca >= 0, cb >= 0
        both = free_a & free_b
        rows = [ca[free_a], cb[free_b], ca[both], cb[both]]
        cols = [ca[free_a], cb[free_b], cb[both], ca[both]]
        vals = [w[free_a], w[free_b], -w[both], -w[both]]
        diagonal = float(vals[0].sum() + vals[1].sum())
        if self.quad is not None and quad_weight:
            quad = self.quad.tocoo()
            rows.append(quad.row)
            cols.append(quad.col)
            vals.append(quad_weight * quad.data)
            diagonal += float(vals[-1][quad.row == quad.col].sum())
        nf = self.n_free
        if diagonal_shift and nf:
            rows.append(np.arange(nf))
            cols.append(np.arange(nf))
            vals.append(np.full(nf, diagonal_shift * diagonal / nf))
        rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
        return sp.csc_matrix((vals, (rows, cols)), shape=(nf, nf))


@dataclass(frozen=True)
class _Evaluation:
    """The energy at one point, and what its gradient there needs."""

    y: np.ndarray
    vectors: np.ndarray  # (s, 3) spring vectors
    length: np.ndarray
    stretch: np.ndarray  # length - rest
    energy: float
    quad_force: np.ndarray | None  # the quadratic term's gradient


class SpringEnergy:
    """Spring energy of one shape over a :class:`FreeLayout`.

    Parameters
    ----------
    layout : FreeLayout
    rest, stiffness : (s,) float arrays
        Rest length and constant of every spring of the network (the layout keeps its own).
    quad_weight : float
        Weight of the layout's quadratic term (0 leaves it out).
    quad_linear : (n, 3) float array, optional
        ``c`` of the quadratic term, over all vertices (already weighted).
    """

    def __init__(
        self,
        layout: FreeLayout,
        rest: np.ndarray,
        stiffness: np.ndarray,
        quad_weight: float = 0.0,
        quad_linear: np.ndarray | None = None,
        center: np.ndarray | None = None,
    ) -> None:
        self.layout = layout
        self.rest = np.asarray(rest, dtype=np.float64)[layout.spring_index]
        self.stiffness = np.asarray(stiffness, dtype=np.float64)[layout.spring_index]
        self.quad_weight = float(quad_weight) if layout.quad is not None else 0.0
        self._last: _Evaluation | None = None
        if self.quad_weight:
            lin = np.zeros((layout.n_free, 3))
            if quad_linear is not None:
                lin = np.asarray(quad_linear, dtype=np.float64)[layout.free_index]
            self.quad_linear = lin - self.quad_weight * layout.quad_fixed
            # The quadratic is evaluated about ``center`` (the starting state): its value there
            # is a large constant, and subtracting it keeps the energy differences that the
            # line search compares far above round-off.
            self.center = (
                np.zeros((layout.n_free, 3)) if center is None else np.asarray(center, float)
            )
            self.center_force = self.quad_weight * (layout.quad @ self.center) - self.quad_linear
        else:
            self.quad_linear = None

    @property
    def n_free(self) -> int:
        return self.layout.n_free

    # -- evaluation ---------------------------------------------------------------------------

    def spring_vectors(self, y: np.ndarray) -> np.ndarray:
        """(s, 3) vectors ``x_i - x_j`` of every kept spring."""
        return self.layout.incidence @ y + self.layout.offset

    def _evaluate(self, y: np.ndarray) -> _Evaluation:
        """What the energy and its gradient at ``y`` share. The line search asks for the energy
        at a trial point, then for the gradient at the same array once it is accepted, so the
        last evaluation is kept: a copy, compared by value, so that an array changed in place
        is not mistaken for it."""
        last = self._last
        if last is not None and last.y.shape == y.shape and np.array_equal(last.y, y):
            return last
        d = self.spring_vectors(y)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        stretch = length - self.rest
        e = 0.5 * _weighted_square_sum(self.stiffness, stretch)
        quad_force = None
        if self.quad_weight:
            dy = y - self.center
            qdy = self.quad_weight * (self.layout.quad @ dy)
            e += float(np.einsum("ij,ij->", dy, 0.5 * qdy + self.center_force))
            quad_force = qdy + self.center_force
        self._last = _Evaluation(np.array(y, dtype=np.float64), d, length, stretch, e, quad_force)
        return self._last

    def energy(self, y: np.ndarray) -> float:
        return self._evaluate(y).energy

    def energy_gradient(self, y: np.ndarray) -> tuple[float, np.ndarray]:
        """Energy and its (f, 3) gradient (minus the net force on each free vertex)."""
        at = self._evaluate(y)
        scale = self.stiffness * at.stretch / np.maximum(at.length, _TINY)
        g = self.layout.incidence_t @ (scale[:, None] * at.vectors)
        if at.quad_force is not None:
            g += at.quad_force
        return at.energy, g

    def _hessian_terms(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit directions and the along/across coefficients of each spring's 3x3 block.

        Block ``k [u u^T + c (I - u u^T)]`` with ``c = 1 - r / l``; ``c`` is clamped at 0 so the
        block is positive semidefinite (a compressed spring's negative transverse stiffness is
        dropped: the projection that keeps Newton's direction a descent direction).
        """
        d = self.spring_vectors(y)
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        u = d / np.maximum(length, _TINY)[:, None]
        along = self.stiffness
        across = self.stiffness * np.clip(1.0 - self.rest / np.maximum(length, _TINY), 0.0, None)
        return u, along, across

    def hessian(self, y: np.ndarray) -> sp.csc_matrix:
        """Assembled (3f, 3f) projected Hessian at ``y``, vertex-major (vertex 0: x, y, z first)."""
        u, along, across = self._hessian_terms(y)
        blocks = (along - across)[:, None, None] * (u[:, :, None] * u[:, None, :])
        blocks += across[:, None, None] * np.eye(3)
        ca, cb = self.layout.end_columns
        rows, cols, vals = [], [], []
        r3 = np.arange(3)
        for p, q, sign in ((ca, ca, 1.0), (cb, cb, 1.0), (ca, cb, -1.0), (cb, ca, -1.0)):
            ok = (p >= 0) & (q >= 0)
            rr = (3 * p[ok])[:, None, None] + r3[None, :, None]
            cc = (3 * q[ok])[:, None, None] + r3[None, None, :]
            rows.append(np.broadcast_to(rr, (len(rr), 3, 3)).ravel())
            cols.append(np.broadcast_to(cc, (len(cc), 3, 3)).ravel())
            vals.append((sign * blocks[ok]).ravel())
        size = 3 * self.n_free
        h = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size)
        )
        if self.quad_weight:
            h = h + self.quad_weight * sp.kron(self.layout.quad, sp.identity(3))
        return sp.csc_matrix(h)

    def gradient_norm(self, g: np.ndarray) -> float:
        return float(np.sqrt(np.einsum("ij,ij->", g, g)))
