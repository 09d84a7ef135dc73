# SPDX-License-Identifier: GPL-3.0-or-later
"""Polygon connectivity: parsing and checking faces, triangulation, edges and edge-face adjacency.

Only connectivity lives here; positions never enter. Everything is vectorised over flat
``(sizes, indices)`` polygon arrays so that 200k-polygon meshes are handled in milliseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class Polygons:
    """Polygons given as flat arrays, the way Blender stores them.

    Parameters
    ----------
    sizes : (m,) int array
        Corner count of each polygon.
    indices : (sizes.sum(),) int array
        Vertex index of each corner, polygon after polygon.
    """

    sizes: np.ndarray
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class PolygonMesh:
    """Checked polygon connectivity of a mesh with ``n_vertices`` vertices.

    Polygons with fewer than three distinct corners are dropped when the mesh is built;
    ``n_degenerate`` says how many were.
    """

    n_vertices: int
    sizes: np.ndarray
    indices: np.ndarray
    n_degenerate: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_polygons(self) -> int:
        return len(self.sizes)

    @cached_property
    def offsets(self) -> np.ndarray:
        """(m + 1,) start of each polygon in ``indices``."""
        return np.concatenate([[0], np.cumsum(self.sizes)])

    @cached_property
    def corner_polygon(self) -> np.ndarray:
        """(corners,) polygon of each corner."""
        return np.repeat(np.arange(self.n_polygons), self.sizes)

    def corner_shift(self, shift: int) -> np.ndarray:
        """Vertex at corner ``i + shift`` of the same polygon, for every corner ``i`` (cyclic)."""
        start = self.offsets[:-1][self.corner_polygon]
        local = np.arange(len(self.indices)) - start
        size = self.sizes[self.corner_polygon]
        return self.indices[start + (local + shift) % size]

    @cached_property
    def triangles(self) -> np.ndarray:
        """(t, 3) fan triangulation of every polygon, in polygon order."""
        n_tri = self.sizes - 2
        poly = np.repeat(np.arange(self.n_polygons), n_tri)
        first = np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
        j = np.arange(len(poly)) - first + 1
        base = self.offsets[:-1][poly]
        return np.stack(
            [self.indices[base], self.indices[base + j], self.indices[base + j + 1]], axis=1
        )

    @cached_property
    def triangle_polygon(self) -> np.ndarray:
        """(t,) polygon each triangle of :attr:`triangles` comes from."""
        return np.repeat(np.arange(self.n_polygons), self.sizes - 2)

    @cached_property
    def _edge_occurrences(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.indices
        b = self.corner_shift(1)
        edges, occurrence_edge = unique_pairs(np.minimum(a, b), np.maximum(a, b), self.n_vertices)
        return edges, occurrence_edge

    @property
    def edges(self) -> np.ndarray:
        """(e, 2) unique polygon edges, each as a sorted vertex pair."""
        return self._edge_occurrences[0]

    @property
    def occurrence_edge(self) -> np.ndarray:
        """(corners,) edge of the side that starts at each corner."""
        return self._edge_occurrences[1]

    def has_edge(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether each ``(a[i], b[i])`` is a polygon edge."""
        n = self.n_vertices
        keys = self.edges[:, 0] * n + self.edges[:, 1]
        query = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
        slot = np.minimum(np.searchsorted(keys, query), max(len(keys) - 1, 0))
        return (keys[slot] == query) if len(keys) else np.zeros(len(query), dtype=bool)

    @cached_property
    def edge_face_count(self) -> np.ndarray:
        """(e,) number of polygons around each edge: 1 on open boundaries, >2 when non-manifold."""
        return np.bincount(self.occurrence_edge, minlength=len(self.edges))

    @property
    def n_nonmanifold_edges(self) -> int:
        return int(np.count_nonzero(self.edge_face_count > 2))

    @cached_property
    def vertex_used(self) -> np.ndarray:
        """(n,) True for vertices that are a corner of some polygon."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.indices] = True
        return used

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """(n, n) symmetric 0/1 vertex adjacency along polygon edges."""
        e = self.edges
        n = self.n_vertices
        ones = np.ones(2 * len(e), dtype=np.int8)
        rows = np.concatenate([e[:, 0], e[:, 1]])
        cols = np.concatenate([e[:, 1], e[:, 0]])
        return sp.csr_matrix((ones, (rows, cols)), shape=(n, n))

    def grow(self, mask: np.ndarray, rings: int) -> np.ndarray:
        """``mask`` (n,) of vertices, widened by ``rings`` rings of edge neighbours."""
        grown = np.asarray(mask, dtype=bool)
        for _ in range(rings):
            grown = grown | ((self.adjacency @ grown.astype(np.int8)) > 0)
        return grown

    @cached_property
    def components(self) -> tuple[int, np.ndarray]:
        """Connected parts along polygon edges: ``(count, label per vertex)``.

        Loose vertices each form a part of their own.
        """
        count, labels = connected_components(self.adjacency, directed=False)
        return int(count), labels


def any_corner(mask: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(c,) whether some corner of each cell (a row of vertex indices: a triangle, a spring)
    is in ``mask``; ``mask[cells].any(axis=1)`` at a fraction of its cost."""
    hit = mask[cells[:, 0]].copy()
    for k in range(1, cells.shape[1]):
        hit |= mask[cells[:, k]]
    return hit


def all_corners(mask: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(c,) whether every corner of each cell is in ``mask``."""
    hit = mask[cells[:, 0]].copy()
    for k in range(1, cells.shape[1]):
        hit &= mask[cells[:, k]]
    return hit


def unique_pairs(
    low: np.ndarray, high: np.ndarray, n_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct ``(low, high)`` rows, sorted, and the row each input maps to.

    Rows are packed into one int64 key: ``np.unique(..., axis=0)`` is many times slower.
    """
    keys = low.astype(np.int64) * n_vertices + high
    unique, inverse = np.unique(keys, return_inverse=True)
    pairs = np.stack([unique // n_vertices, unique % n_vertices], axis=1)
    return pairs, inverse.ravel()


def polygon_mesh(faces, n_vertices: int) -> PolygonMesh:
    """Check ``faces`` against ``n_vertices`` and build a :class:`PolygonMesh`.

    Parameters
    ----------
    faces : (m, k) int array with k >= 3, a sequence of polygons, or :class:`Polygons`
        Corner vertex indices, 0-based.
    n_vertices : int
        Number of vertices the indices refer to.

    Raises
    ------
    ValueError
        When the faces are not integers, a polygon has fewer than three corners, an index is
        out of range, or no polygon is left after dropping degenerate ones.
    """
    sizes, indices = _flatten_faces(faces)
    if len(sizes) == 0:
        raise ValueError("faces: expected at least one polygon, got none")
    if np.any(sizes < 3):
        bad = int(np.flatnonzero(sizes < 3)[0])
        raise ValueError(
            f"faces: every polygon needs at least 3 corners, polygon {bad} has {int(sizes[bad])}"
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= n_vertices):
        bad = int(np.flatnonzero((indices < 0) | (indices >= n_vertices))[0])
        raise ValueError(
            f"faces: vertex indices must lie in [0, {n_vertices - 1}] for {n_vertices} vertices, "
            f"found {int(indices[bad])}"
        )
    sizes, indices, n_degenerate = _drop_degenerate(sizes, indices)
    if len(sizes) == 0:
        raise ValueError(
            f"faces: all {n_degenerate} polygons are degenerate (fewer than 3 distinct corners)"
        )
    return PolygonMesh(n_vertices, sizes, indices, n_degenerate)


def _flatten_faces(faces) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(faces, Polygons):
        sizes = np.asarray(faces.sizes)
        indices = np.asarray(faces.indices)
        _require_integer(sizes, "Polygons.sizes")
        _require_integer(indices, "Polygons.indices")
        sizes = sizes.astype(np.int64).ravel()
        indices = indices.astype(np.int64).ravel()
        if sizes.sum() != len(indices):
            raise ValueError(
                f"Polygons: sizes add up to {int(sizes.sum())} corners, indices hold {len(indices)}"
            )
        return sizes, indices
    if isinstance(faces, np.ndarray):
        if faces.ndim != 2 or faces.shape[1] < 3:
            raise ValueError(
                f"faces: expected an (m, 3) or (m, 4) integer array, got shape {faces.shape}"
            )
        _require_integer(faces, "faces")
        return np.full(len(faces), faces.shape[1], dtype=np.int64), faces.astype(np.int64).ravel()
    if not isinstance(faces, Sequence) or isinstance(faces, str | bytes):
        raise ValueError(
            "faces: expected an integer array or a sequence of polygons, "
            f"got {type(faces).__name__}"
        )
    polygons = [np.asarray(p) for p in faces]
    for i, p in enumerate(polygons):
        if p.ndim != 1:
            raise ValueError(f"faces: polygon {i} should be a flat list of indices, got {p.shape}")
        if p.size:
            _require_integer(p, f"faces: polygon {i}")
    sizes = np.array([p.size for p in polygons], dtype=np.int64)
    indices = (
        np.concatenate([p.astype(np.int64) for p in polygons])
        if polygons
        else np.zeros(0, np.int64)
    )
    return sizes, indices


def _require_integer(a: np.ndarray, what: str) -> None:
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{what}: expected integer vertex indices, got dtype {a.dtype}")


def _drop_degenerate(sizes: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove cyclically repeated corners, then polygons that still repeat a vertex or have < 3."""
    poly = np.repeat(np.arange(len(sizes)), sizes)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    local = np.arange(len(indices)) - offsets[:-1][poly]
    nxt = indices[offsets[:-1][poly] + (local + 1) % sizes[poly]]
    keep = indices != nxt
    if not keep.all():
        indices = indices[keep]
        poly = poly[keep]
        sizes = np.bincount(poly, minlength=len(sizes))
    # A vertex repeated anywhere in a polygon makes it degenerate (a bow-tie or a sliver).
    order = np.lexsort((indices, poly))
    same = (poly[order][1:] == poly[order][:-1]) & (indices[order][1:] == indices[order][:-1])
    bad = np.zeros(len(sizes), dtype=bool)
    bad[poly[order][1:][same]] = True
    bad |= sizes < 3
    n_bad = int(bad.sum())
    if n_bad:
        keep_corner = ~bad[poly]
        indices = indices[keep_corner]
        sizes = sizes[~bad]
    return sizes, indices, n_bad
