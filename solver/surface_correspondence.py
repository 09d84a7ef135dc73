# SPDX-License-Identifier: GPL-3.0-or-later
"""Where each vertex of a target of another topology lies on the source's surface.

A target with its own vertices and faces gets the transfer through a source of its own
topology: each target vertex is bound to a point of the source's surface (a triangle and
barycentric weights), and those points, read on the source at rest and deformed, are a source
and a deformed source with the target's connectivity. The same-topology transfer then runs on
the target's own springs and frames. The binding comes from geometry alone:

1. the source is moved onto the target, a scale per axis (a taller, broader body is not a
   uniformly larger one), two ways: the vertices' centroids and spreads, and the bounding
   boxes (which no crowding of vertices moves). Each start takes the fit's first, stiffest
   step, and the fit goes on from the one that stretched the source less (:func:`stretch`):
   closest points hold a surface, not where along a body a point sits;
2. a non-rigid fit keeps the source's own shape detail (its uniform Laplacian, squared) while
   each source vertex is pulled to its closest point of the target and each target vertex
   pulls its closest point of the source, with the detail's stiffness going from stiff to
   loose (after Sumner and Popovic 2004's correspondence phase, without markers). A closest
   point is one on a triangle facing the point's own way (:data:`FACING_COSINE`) and, in the
   fit, where both surfaces bend alike (:func:`surface_bend`, :data:`BEND_WEIGHT`): the
   nearest surface is often the wrong side of a thin part, or the skin next to a lid's rim;
3. each target vertex is bound to its closest point of the fitted source.

Landmarks help where geometry alone is ambiguous: pairs of vertex sets, one on each mesh, that
are the same feature (a point, the rim of a lid, the line of the lips). Throughout the fit
each source vertex of a set is pulled, :data:`LANDMARK_WEIGHT` times harder than by the
surface, to the nearest target vertex of its pair, and each target vertex of the set pulls the
nearest source vertex of it.

bench/other_topology_prototype.py and bench/other_topology_targets.py measure the choices
(docs/benchmarks.md). The binding is as good as the fit:
where the fit slides one surface's features over the other's (a thin eyelid onto the skin
above it), the transfer there carries the wrong part's motion. :class:`Correspondence` says how
far the fit stayed from the target and how much of the target it folds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .mesh_geometry import cross, vertex_normals
from .rigid_alignment import fit_rigid
from .sparse_factorization import FactorizedSPD

# The detail's stiffness against the pulls, from stiff to loose, and the fits at each.
STIFFNESS = (10.0, 3.0, 1.0, 0.3, 0.1, 0.03)
FITS_PER_STIFFNESS = 3
# Triangles searched per point: those around this many nearest vertices.
CANDIDATE_VERTICES = 5
# A point is matched to a triangle facing within 60 degrees of its own normal when one is in
# reach: the nearest surface is often the wrong side of a thin part, or the skin next to a
# lid. 0.5 against 0 and 0.7 in bench/results/other_topology_targets.md.
FACING_COSINE = 0.5
# How much a difference of surface_bend weighs in closest points, in mean edges per unit: a
# lid's rim is matched to a rim, not to the flat skin next to it (0.5, 1 and 1.5 measured,
# docs/benchmarks.md).
BEND_WEIGHT = 1.0
# A landmark's pull against a surface point's (bench/results/other_topology_targets.md).
LANDMARK_WEIGHT = 100.0
# A target with fewer vertices than this share of its source's is coarse: its face's features
# are a few vertices each, and a fit from geometry alone binds them millimetres off. Landmarks
# fix most of it (bench/results/other_topology_targets.md: an 801-vertex copy of a 13.7k
# proxy, expressions 0.669 without, 0.393 with 7-11 point landmarks; the proxies themselves
# 0.276 and 0.215).
COARSE_TARGET_SHARE = 0.25
# The source does not cover the target when more than UNCOVERED_SHARE of the target's vertices
# lie farther than FAR of the target's size from the fitted source (two parts where the source
# has one), or more than OVERHANG_SHARE of the fitted source's vertices lie that far from the
# target (a head stretched over a body). The proxies of a body meet neither (0.000 and 0.000);
# two tubes under one gave 0.60 and 0.42, a head onto a body 0.002 and 0.055.
FAR = 0.01
# The share of the target's vertices that may lie FAR from the fitted source.
UNCOVERED_SHARE = 0.05
# The share of the fitted source's vertices that may lie FAR from the target.
OVERHANG_SHARE = 0.02


class UncoveredTargetError(ValueError):
    """The source, fitted onto the target, does not cover it: no binding can be trusted."""


@dataclass
class SurfaceBinding:
    """Each target vertex as a point of the source's surface: ``corners`` (k, 3) source
    vertices and ``weights`` (k, 3) barycentric weights."""

    corners: np.ndarray
    weights: np.ndarray

    def read(self, source_positions: np.ndarray) -> np.ndarray:
        """(k, 3) the bound points on a shape of the source (at rest, or deformed)."""
        return np.einsum("kc,kcd->kd", self.weights, source_positions[self.corners])


@dataclass
class Correspondence:
    """The binding of a target onto a source, and how well the fit found it.

    ``distance`` is each target vertex's distance to the fitted source, as a share of the
    target's size; ``folded_share`` the share of target triangles whose bound image on the
    source has under a hundredth of their area (many target vertices on one spot: the
    transfer there is flat) or faces the other way; ``landmarks`` how many landmarks held the
    fit.
    """

    binding: SurfaceBinding
    distance: np.ndarray
    folded_share: float
    landmarks: int = 0
    seconds: float = 0.0

    def wants_landmarks(self, n_source: int) -> bool:
        """Whether the target is coarse against its source of ``n_source`` vertices
        (:data:`COARSE_TARGET_SHARE`) and no landmark held its fit: a feature of its face is
        then a few vertices, which geometry alone binds millimetres off."""
        return self.landmarks == 0 and len(self.distance) < COARSE_TARGET_SHARE * n_source


Landmarks = Sequence[tuple[np.ndarray, np.ndarray]]

# The binding a pair gets: raise it when what this module finds for the same inputs changes,
# so that bindings kept with earlier results (in .blend files) are found again.
VERSION = 2


def check_correspondence(correspondence, n_source: int, n_target: int) -> None:
    """Raise a ``ValueError`` unless ``correspondence`` binds ``n_target`` vertices to a
    source of ``n_source``."""
    if not isinstance(correspondence, Correspondence):
        raise ValueError(
            f"correspondence: expected a Correspondence, got {type(correspondence).__name__}"
        )
    binding = correspondence.binding
    for name, array, shape in (
        ("binding.corners", binding.corners, (n_target, 3)),
        ("binding.weights", binding.weights, (n_target, 3)),
        ("distance", correspondence.distance, (n_target,)),
    ):
        if np.shape(array) != shape:
            raise ValueError(
                f"correspondence.{name}: expected shape {shape}, got {np.shape(array)}"
            )
    corners = binding.corners
    if (
        not np.issubdtype(corners.dtype, np.integer)
        or corners.min() < 0
        or (corners.max() >= n_source)
    ):
        raise ValueError(
            f"correspondence.binding.corners: expected indices of the source's {n_source} vertices"
        )
    if not np.all(np.isfinite(binding.weights)):
        raise ValueError("correspondence.binding.weights: expected finite weights")
    landmarks = correspondence.landmarks
    if not isinstance(landmarks, int | np.integer) or landmarks < 0:
        raise ValueError(
            f"correspondence.landmarks: expected a count of landmarks, got {landmarks!r}"
        )


def check_landmarks(landmarks, n_source: int, n_target: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``landmarks`` as a list of (source vertices, target vertices) index arrays, checked.

    Raises
    ------
    ValueError
        Naming the landmark that is not a pair of non-empty index sets of the two meshes.
    """
    out = []
    for k, pair in enumerate(landmarks):
        try:
            source_ids, target_ids = pair
        except (TypeError, ValueError):
            raise ValueError(
                f"landmarks[{k}]: expected a pair (source vertices, target vertices)"
            ) from None
        ids = []
        for side, value, n in (("source", source_ids, n_source), ("target", target_ids, n_target)):
            a = np.atleast_1d(np.asarray(value))
            if a.size == 0 or a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(
                    f"landmarks[{k}]: expected the {side} vertices as a non-empty 1-d array of "
                    f"indices, got shape {a.shape} of {a.dtype}"
                )
            if a.min() < 0 or a.max() >= n:
                raise ValueError(
                    f"landmarks[{k}]: {side} vertex {int(a.max() if a.max() >= n else a.min())} "
                    f"is not among the {side}'s {n} vertices"
                )
            ids.append(np.unique(a.astype(np.int64)))
        out.append((ids[0], ids[1]))
    return out


def find_correspondence(
    source: np.ndarray,
    source_triangles: np.ndarray,
    target: np.ndarray,
    target_triangles: np.ndarray,
    landmarks: Landmarks = (),
) -> Correspondence:
    """The correspondence of ``target``'s vertices onto ``source``'s surface (module docstring),
    held at ``landmarks`` (checked pairs, :func:`check_landmarks`).

    Raises
    ------
    UncoveredTargetError
        When the fitted source does not cover the target (:data:`UNCOVERED_SHARE`,
        :data:`OVERHANG_SHARE`).
    """
    fitted = fit_onto(source, source_triangles, target, target_triangles, landmarks)
    target_normals = vertex_normals(target, target_triangles)
    points, triangle, weights = closest_points(target, fitted, source_triangles, target_normals)
    size = float(np.linalg.norm(np.ptp(target, axis=0))) or 1.0
    distance = np.linalg.norm(points - target, axis=1) / size
    on_target, _, _ = closest_points(fitted, target, target_triangles)
    overhang = np.linalg.norm(on_target - fitted, axis=1) / size
    uncovered, hanging = float(np.mean(distance > FAR)), float(np.mean(overhang > FAR))
    if uncovered > UNCOVERED_SHARE or hanging > OVERHANG_SHARE:
        what = (
            f"{uncovered:.0%} of its vertices lie"
            if uncovered > UNCOVERED_SHARE
            else f"{hanging:.0%} of the source's vertices stay"
        )
        raise UncoveredTargetError(
            f"target_rest: {what} farther than {FAR:.0%} of its size from the other mesh once "
            "the source is fitted onto it: the source does not cover the target (another "
            "body part, or a mesh much larger or smaller than the source)"
        )
    binding = SurfaceBinding(source_triangles[triangle], weights)
    folded = _folded_share(binding, source, target, target_triangles)
    return Correspondence(binding, distance, folded, len(landmarks))


def fit_onto(
    source: np.ndarray,
    source_triangles: np.ndarray,
    target: np.ndarray,
    target_triangles: np.ndarray,
    landmarks: Landmarks = (),
) -> np.ndarray:
    """The source's vertices moved onto the target's surface, keeping the source's detail
    and pulled together at ``landmarks`` (steps 1 and 2 of the module docstring)."""
    starts = [_moment_start(source, target), _box_start(source, target)]
    if len(landmarks) >= 3:
        # The surfaces alone cannot say how a symmetric part is turned: the landmarks can.
        for k, moved in enumerate(starts):
            ends = [(moved[s].mean(axis=0), target[t].mean(axis=0)) for s, t in landmarks]
            ours, theirs = (np.array(side) for side in zip(*ends, strict=True))
            starts[k] = fit_rigid(ours, theirs).apply(moved)
    fit = _Fit(source, source_triangles, target, target_triangles, landmarks)
    # Closest points hold a surface, not where along a body a point sits: from a start that
    # lies along it otherwise, the fit reaches the target by stretching the source. Each start
    # takes the first fit; the fit goes on from the one that stretched the source less.
    schedule = [stiffness for stiffness in STIFFNESS for _ in range(FITS_PER_STIFFNESS)]
    first = [fit.run(moved, schedule[:1]) for moved in starts]
    moved, detail = min(first, key=lambda fitted: stretch(source, fitted[0], fit.edges))
    return fit.run(moved, schedule[1:], detail)[0]


def _moment_start(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The source moved onto the target's vertex centroid and per-axis spread."""
    spread = np.maximum(source.std(axis=0), 1e-300)
    return (source - source.mean(axis=0)) * (target.std(axis=0) / spread) + target.mean(axis=0)


def _box_start(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The source's bounding box moved onto the target's, per axis: where a mesh crowds its
    vertices (a decimated body keeps them in the face and the hands) does not move it."""
    low, high = source.min(axis=0), source.max(axis=0)
    target_low, target_high = target.min(axis=0), target.max(axis=0)
    scale = (target_high - target_low) / np.maximum(high - low, 1e-300)
    return (source - 0.5 * (low + high)) * scale + 0.5 * (target_low + target_high)


def stretch(source: np.ndarray, fitted: np.ndarray, edges: np.ndarray) -> float:
    """How much ``fitted`` stretches ``source``'s edges, scale aside: the mean absolute log
    of each edge's length ratio against their median."""
    rest = np.linalg.norm(source[edges[:, 0]] - source[edges[:, 1]], axis=1)
    now = np.linalg.norm(fitted[edges[:, 0]] - fitted[edges[:, 1]], axis=1)
    usable = rest > 0
    ratio = np.maximum(now[usable], 1e-300) / rest[usable]
    if not len(ratio):
        return 0.0
    return float(np.mean(np.abs(np.log(ratio / np.median(ratio)))))


class _Fit:
    """The non-rigid fit of a source onto a target (step 2), run from a start."""

    def __init__(
        self,
        source: np.ndarray,
        source_triangles: np.ndarray,
        target: np.ndarray,
        target_triangles: np.ndarray,
        landmarks: Landmarks,
    ) -> None:
        n = len(source)
        self.n, self.source_triangles = n, source_triangles
        self.target, self.target_triangles, self.landmarks = target, target_triangles, landmarks
        self.edges = unique_edges(source_triangles)
        laplacian = uniform_laplacian(n, source_triangles)
        self.detail_matrix = (laplacian.T @ laplacian).tocsc()
        self.back = n / len(target)  # both pulls weigh alike over the whole surface
        self.rows = np.repeat(np.arange(len(target)), 3)
        self.identity = sp.identity(n, format="csc")
        self.target_normals = vertex_normals(target, target_triangles)
        self.to_target = self.to_source = None
        weight = _bend_weight(source, source_triangles, target, target_triangles, landmarks)
        if weight > 0:
            # How each surface bends, at rest: what the fit matches besides position. Both in
            # units of the target's typical bend, within 4 of them: a few sharp tips must not
            # decide.
            source_bend = surface_bend(source, source_triangles)
            target_bend = surface_bend(target, target_triangles)
            typical = float(np.median(np.abs(target_bend))) or 1.0
            source_bend = np.clip(source_bend / typical, -4.0, 4.0)
            target_bend = np.clip(target_bend / typical, -4.0, 4.0)
            self.to_target = (source_bend, target_bend, weight)
            self.to_source = (target_bend, source_bend, weight)

    def run(
        self, moved: np.ndarray, stiffnesses: Sequence[float], detail: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``moved`` fitted once at each of ``stiffnesses`` in turn, keeping ``detail`` (the
        shape of the start, which a fit that goes on passes back); returns both."""
        if detail is None:
            detail = self.detail_matrix @ moved
        target, triangles = self.target, self.source_triangles
        for stiffness in stiffnesses:
            moved_normals = vertex_normals(moved, triangles)
            pull, _, _ = closest_points(
                moved, target, self.target_triangles, moved_normals, self.to_target
            )
            _, triangle, weights = closest_points(
                target, moved, triangles, self.target_normals, self.to_source
            )
            bind = sp.csr_matrix(
                (weights.ravel(), (self.rows, triangles[triangle].ravel())),
                (len(target), self.n),
            )
            matrix = stiffness * self.detail_matrix + self.identity + self.back * (bind.T @ bind)
            right = stiffness * detail + pull + self.back * (bind.T @ target)
            if self.landmarks:
                held, at = _landmark_pulls(moved, target, self.landmarks)
                marks = sp.csr_matrix(
                    (np.ones(len(held)), (np.arange(len(held)), held)), (len(held), self.n)
                )
                matrix = matrix + LANDMARK_WEIGHT * (marks.T @ marks)
                right = right + LANDMARK_WEIGHT * (marks.T @ at)
            moved = FactorizedSPD(matrix.tocsc()).solve(right)
        return moved, detail


def _bend_weight(
    source: np.ndarray,
    source_triangles: np.ndarray,
    target: np.ndarray,
    target_triangles: np.ndarray,
    landmarks: Landmarks,
) -> float:
    """The length a unit of bend difference counts as in the fit's closest points: BEND_WEIGHT
    mean edges of the target, less as the two meshes' resolutions part (a bend measured over
    long edges is not the one over short edges), and none with landmarks, which say where
    the features are (both at once pull a lid two ways)."""
    if landmarks:
        return 0.0

    def mean_edge(vertices: np.ndarray, triangles: np.ndarray) -> float:
        first = vertices[triangles[:, 1]] - vertices[triangles[:, 0]]
        return float(np.mean(np.linalg.norm(first, axis=1))) if len(first) else 0.0

    ours, theirs = mean_edge(source, source_triangles), mean_edge(target, target_triangles)
    if min(ours, theirs) <= 0:
        return 0.0
    return BEND_WEIGHT * theirs * (min(ours, theirs) / max(ours, theirs)) ** 2


def surface_bend(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(n,) how much the surface bends at each vertex, of either sign (a curvature, in one
    over the positions' unit): the umbrella vector (the mean of the neighbours minus the
    vertex) along the normal, over the square of the mean length of the vertex's edges. A
    rim, a crease and a tip stand out; flat skin is near 0, at any resolution."""
    n = len(vertices)
    laplacian = uniform_laplacian(n, triangles)
    degree = np.maximum(laplacian.diagonal(), 1.0)
    umbrella = -(laplacian @ vertices) / degree[:, None]
    along = np.einsum("ij,ij->i", umbrella, vertex_normals(vertices, triangles))
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    ends = edges.ravel()
    mean_edge = np.bincount(ends, np.repeat(lengths, 2), n) / np.maximum(
        np.bincount(ends, minlength=n), 1
    )
    # A vertex on no edge (loose) bends nowhere.
    return np.divide(along, mean_edge**2, out=np.zeros(n), where=mean_edge > 0)


def _landmark_pulls(
    moved: np.ndarray, target: np.ndarray, landmarks: Landmarks
) -> tuple[np.ndarray, np.ndarray]:
    """Per landmark pull: the source vertex pulled and the target point it is pulled to. Each
    source vertex of a set goes to the nearest target vertex of its pair, and each target
    vertex of the set takes the nearest source vertex of it."""
    held, at = [np.zeros(0, dtype=np.int64)], [np.zeros((0, 3))]
    for source_ids, target_ids in landmarks:
        _, nearest = cKDTree(target[target_ids]).query(moved[source_ids])
        held += [source_ids]
        at += [target[target_ids[nearest]]]
        _, nearest = cKDTree(moved[source_ids]).query(target[target_ids])
        held += [source_ids[nearest]]
        at += [target[target_ids]]
    return np.concatenate(held), np.concatenate(at)


def unique_edges(triangles: np.ndarray) -> np.ndarray:
    """(e, 2) the triangles' edges, each once, lower index first."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def uniform_laplacian(n: int, triangles: np.ndarray) -> sp.csr_matrix:
    """The graph Laplacian of the triangles' edges (degree minus adjacency)."""
    edges = unique_edges(triangles)
    ones = np.ones(len(edges))
    adjacency = sp.coo_matrix((ones, (edges[:, 0], edges[:, 1])), shape=(n, n))
    adjacency = (adjacency + adjacency.T).tocsr()
    return (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()


def closest_points(
    points: np.ndarray,
    vertices: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None = None,
    bends: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point: the closest point of the triangle mesh, its triangle and barycentric
    weights (among the triangles around its :data:`CANDIDATE_VERTICES` nearest vertices).

    With the points' unit ``normals`` (k, 3), the closest of the triangles facing within
    :data:`FACING_COSINE` of the point's normal, where there is one among the candidates.
    With ``bends`` (the points' and the mesh vertices' :func:`surface_bend`, and a length), a
    point where the two surfaces bend apart counts as that length times the difference
    farther away.
    """
    n, m = len(vertices), len(triangles)
    corner_triangle = np.repeat(np.arange(m), 3)
    vertex_triangles = sp.csr_matrix(
        (np.ones(len(corner_triangle)), (triangles.ravel(), corner_triangle)), shape=(n, m)
    )
    k = min(CANDIDATE_VERTICES, n)
    _, near = cKDTree(vertices).query(points, k=k)
    rows = vertex_triangles[near.reshape(len(points), k).ravel()]
    owner = np.repeat(np.arange(len(points)), k)
    owner = np.repeat(owner, np.diff(rows.indptr))
    # Each (point, triangle) once, in the order of the points: neighbouring vertices share
    # most of their triangles.
    pair = np.unique(owner * np.int64(m) + rows.indices)
    owner, tri = pair // m, pair % m
    # Each triangle's corner, edges and their products once; the pairs gather them.
    a = vertices[triangles[:, 0]]
    ab, ac = vertices[triangles[:, 1]] - a, vertices[triangles[:, 2]] - a
    squares = (
        np.einsum("ij,ij->i", ab, ab),
        np.einsum("ij,ij->i", ab, ac),
        np.einsum("ij,ij->i", ac, ac),
    )
    closest, weights = _closest_on_edges(
        points[owner], a[tri], ab[tri], ac[tri], tuple(x[tri] for x in squares)
    )
    gap = closest - points[owner]
    d = np.einsum("ij,ij->i", gap, gap)
    if bends is not None:
        own, theirs, length = bends
        apart = own[owner] - np.einsum("ic,ic->i", weights, theirs[triangles[tri]])
        d = d + (length * apart) ** 2
    if normals is not None and len(d):
        facing = cross(ab, ac)[tri]
        length = np.linalg.norm(facing, axis=1)
        cosine = np.einsum("ij,ij->i", facing, normals[owner]) / np.where(length > 0, length, 1)
        # Every triangle facing away ranks behind every triangle facing the point.
        d = d + (cosine < FACING_COSINE) * (float(d.max()) + 1.0)
    d = np.nan_to_num(d, nan=np.inf)  # every point gets one of its candidates, whatever
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    nearest = np.minimum.reduceat(d, starts)
    is_min = d == np.repeat(nearest, np.diff(np.r_[starts, len(d)]))
    first = np.flatnonzero(is_min)
    chosen = first[np.unique(owner[first], return_index=True)[1]]
    return closest[chosen], tri[chosen], weights[chosen]


def closest_on_triangles(p: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of (m, 3, 3) triangles to (m, 3) points, and their barycentric weights
    (the Voronoi regions of the corners, edges and face; Ericson 2005, 5.1.5)."""
    a = corners[:, 0]
    return _closest_on_edges(p, a, corners[:, 1] - a, corners[:, 2] - a)


def _closest_on_edges(
    p: np.ndarray,
    a: np.ndarray,
    ab: np.ndarray,
    ac: np.ndarray,
    squares: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_on_triangles` of triangles given by a corner ``a`` and the edges ``ab``
    and ``ac`` from it, with their products ``(ab.ab, ab.ac, ac.ac)`` when known.

    Ericson's six products of the edges with the point's offsets from the corners come from
    two: ``p - b = (p - a) - ab`` and ``p - c = (p - a) - ac``.
    """
    if squares is None:
        squares = (
            np.einsum("ij,ij->i", ab, ab),
            np.einsum("ij,ij->i", ab, ac),
            np.einsum("ij,ij->i", ac, ac),
        )
    aa, bc_, cc = squares
    q = p - a
    d1, d2 = np.einsum("ij,ij->i", ab, q), np.einsum("ij,ij->i", ac, q)
    d3, d4 = d1 - aa, d2 - bc_
    d5, d6 = d1 - bc_, d2 - cc
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denominator = va + vb + vc
    safe = np.where(np.abs(denominator) > 1e-300, denominator, 1.0)
    v, u = vb / safe, vc / safe
    w = np.stack([1.0 - v - u, v, u], axis=1)

    def on_edge(mask: np.ndarray, t: np.ndarray, first: int, second: int) -> None:
        t = np.clip(t[mask], 0.0, 1.0)
        w[mask] = 0.0
        w[mask, first], w[mask, second] = 1.0 - t, t

    def ratio(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return x / np.where(y != 0, y, 1.0)

    on_edge((vc <= 0) & (d1 >= 0) & (d3 <= 0), ratio(d1, d1 - d3), 0, 1)
    on_edge((vb <= 0) & (d2 >= 0) & (d6 <= 0), ratio(d2, d2 - d6), 0, 2)
    on_edge((va <= 0) & (d4 >= d3) & (d5 >= d6), ratio(d4 - d3, (d4 - d3) + (d5 - d6)), 1, 2)
    for mask, corner in (
        ((d1 <= 0) & (d2 <= 0), 0),
        ((d3 >= 0) & (d4 <= d3), 1),
        ((d6 >= 0) & (d5 <= d6), 2),
    ):
        w[mask] = 0.0
        w[mask, corner] = 1.0
    return a + w[:, 1:2] * ab + w[:, 2:3] * ac, w


def _folded_share(
    binding: SurfaceBinding, source: np.ndarray, target: np.ndarray, target_triangles: np.ndarray
) -> float:
    image = binding.read(source)

    def normals(v: np.ndarray) -> np.ndarray:
        t = target_triangles
        return cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])

    own, bound = normals(target), normals(image)
    own_area = np.linalg.norm(own, axis=1)
    flat = np.linalg.norm(bound, axis=1) < 0.01 * own_area
    turned = np.einsum("ij,ij->i", own, bound) < 0
    return float(np.mean(flat | turned)) if len(target_triangles) else 0.0
