# SPDX-License-Identifier: GPL-3.0-or-later
"""Per-triangle and per-spring measures of a shape: the few formulas everything else shares."""

from __future__ import annotations

import numpy as np


def triangle_edges(positions: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, 3) edges of each triangle from its first corner: ``e1 = p1 - p0``, ``e2 = p2 - p0``."""
    # Three gathers of rows, a third of the time of one gather of (t, 3, 3) corners.
    first = positions[triangles[:, 0]]
    return positions[triangles[:, 1]] - first, positions[triangles[:, 2]] - first


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k, 3) cross products, as ``np.cross`` computes them (the same values) at a fraction
    of its cost on many short vectors."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def triangle_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t, 3) unnormalised triangle normals ``e1 x e2`` (their length is twice the area)."""
    return cross(*triangle_edges(positions, triangles))


def spring_lengths(positions: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(s,) distances between the two vertices of each pair."""
    d = positions[pairs[:, 0]] - positions[pairs[:, 1]]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def vertex_normals(
    positions: np.ndarray, triangles: np.ndarray, face: np.ndarray | None = None
) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals; zero for vertices without area around them.
    ``face`` is :func:`triangle_normals` of the same triangles, when the caller has it."""
    if face is None:
        face = triangle_normals(positions, triangles)
    n = len(positions)
    corner = triangles.ravel()
    normals = np.stack(
        [np.bincount(corner, weights=np.repeat(face[:, k], 3), minlength=n) for k in range(3)],
        axis=1,
    )
    length = np.linalg.norm(normals, axis=1)
    return normals / np.where(length > 0, length, 1.0)[:, None]
