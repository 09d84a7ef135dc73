# SPDX-License-Identifier: GPL-3.0-or-later
"""Batches of 3x3 matrices: cofactors and inverses, nearest rotations, their angles and powers.

Vectorised over the first axis: a transfer handles one matrix per triangle or vertex, hundreds
of thousands at once, where LAPACK's one-matrix-at-a-time routines would be slow.

Products over many points are NumPy's own loops (einsum), not BLAS: BLAS splits a long product
over its threads in a way that depends on how many it has, so the last bits of an answer
would change with the machine's cores, or between a worker process and its caller.
"""

from __future__ import annotations

import numpy as np


def apply_3x3(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(n, 3) ``points`` mapped by one (3, 3) ``matrix``: ``points @ matrix.T``."""
    return np.einsum("nj,ij->ni", points, matrix)


def weighted_sum(weights: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``weights @ rows`` for (n,) ``weights`` and (n, k) ``rows``: the rows' weighted sum."""
    return np.einsum("n,nk->k", weights, rows)


def cofactor_3x3(m: np.ndarray) -> np.ndarray:
    """(t, 3, 3) cofactor matrices: ``cof(M) = det(M) M^-T``."""
    c = np.empty_like(m)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            c[:, i, j] = m[:, i1, j1] * m[:, i2, j2] - m[:, i1, j2] * m[:, i2, j1]
    return c


def inverse_3x3(m: np.ndarray) -> np.ndarray:
    """Inverses of (t, 3, 3) matrices by their adjugates (several times faster than LAPACK
    for many small matrices). Singular ones give infinities; callers pass regular ones.
    """
    cof = cofactor_3x3(m)
    det = np.einsum("tij,tij->t", m, cof) / 3.0
    return np.transpose(cof, (0, 2, 1)) / det[:, None, None]


def polar_rotations(m: np.ndarray) -> np.ndarray:
    """Nearest rotations (det +1) to (k, 3, 3) matrices: their orthogonal polar factors.

    Higham's scaled Newton iteration ``X <- (g X + X^-T / g) / 2`` converges in a handful of
    steps for the well-conditioned matrices met here and costs elementwise arithmetic only,
    less than a batched singular value decomposition; matrices with a non-positive
    determinant, or that do not settle, take the decomposition instead.
    """
    m = np.asarray(m, dtype=np.float64)
    k = len(m)
    out = np.empty_like(m)
    flat = m.reshape(k, 9)
    det = np.einsum("ki,ki->k", flat, cofactor_3x3(m).reshape(k, 9)) / 3.0
    size = np.einsum("ki,ki->k", flat, flat)
    newton = np.flatnonzero(det > 1e-9 * np.maximum(size, 1e-300) ** 1.5)
    x = m[newton]
    for _ in range(30):
        cof = cofactor_3x3(x).reshape(-1, 9)
        xf = x.reshape(-1, 9)
        d = np.einsum("ki,ki->k", xf, cof) / 3.0
        inverse_t = cof / d[:, None]
        gamma = np.sqrt(
            np.sqrt(np.einsum("ki,ki->k", inverse_t, inverse_t) / np.einsum("ki,ki->k", xf, xf))
        )
        x_next = 0.5 * (gamma[:, None] * xf + inverse_t / gamma[:, None])
        change = float(np.abs(x_next - xf).max(initial=0.0))
        x = x_next.reshape(-1, 3, 3)
        if change < 1e-12:
            break
    error = np.abs(np.transpose(x, (0, 2, 1)) @ x - np.eye(3)).reshape(-1, 9).max(axis=1)
    settled = error < 1e-10
    out[newton[settled]] = x[settled]
    rest = np.ones(k, dtype=bool)
    rest[newton[settled]] = False
    if rest.any():
        u, _, vt = np.linalg.svd(m[rest])
        flip = np.linalg.det(u @ vt) < 0
        u[flip, :, 2] *= -1.0
        out[rest] = u @ vt
    return out


def rotation_angles(r: np.ndarray) -> np.ndarray:
    """Angles (radians) of (k, 3, 3) rotations."""
    cos = (np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def rotation_axis_matrices(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angles (radians) of (k, 3, 3) rotations and the cross-product matrices ``K`` of their
    unit axes, so that ``R = I + sin(angle) K + (1 - cos(angle)) K^2`` (Rodrigues)."""
    angle = rotation_angles(r)
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], 1)
    norm = np.linalg.norm(axis, axis=1)
    # Near 180 degrees the skew part vanishes; take the axis from the symmetric part instead.
    near_pi = (norm < 1e-6) & (angle > 3.0)
    if near_pi.any():
        sym = (r[near_pi] + np.eye(3)) / 2.0
        col = np.argmax(np.linalg.norm(sym, axis=1), axis=1)
        axis[near_pi] = sym[np.arange(len(col)), :, col]
        norm[near_pi] = np.linalg.norm(axis[near_pi], axis=1)
    axis = axis / np.where(norm > 0, norm, 1.0)[:, None]
    k = np.zeros_like(r)
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    return angle, k


def scale_rotations(r: np.ndarray, factor: float | np.ndarray) -> np.ndarray:
    """Rotations about the same axes by ``factor`` (one, or one per rotation) times the angle:
    0 gives the identity, 1 the rotation, 0.5 half of it, 2 twice."""
    angle, k = rotation_axis_matrices(r)
    theta = factor * angle
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)
