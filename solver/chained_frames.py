# SPDX-License-Identifier: GPL-3.0-or-later
"""The source's rotations carried joint by joint over the target, from what the source holds.

:mod:`solver.local_frames` finds how far each part of the target is turned from the source's
rest (``R``). Turning each source gradient ``Q`` by its own part's turn, ``R Q R^T``, is right
when the source bends a joint at or below the target's turned joint (an elbow bent on a target
whose arm points another way), but wrong when the source bends a joint above it: a torso bent
forward on a target in T-pose carries the arms along in the world's axes, and ``R Q R^T`` would
turn the torso's bend by the arm's T-pose (Kircher and Garland 2008 make the same point for
frames: what composes along a body are relative rotations, not absolute ones).

So the source's rotation field ``U`` (its gradients' rotations, diffused a little) is walked
along a tree over the target's surface, grown from what the source holds still, and composed
one stretch of ``R`` at a time: along a stretch where the target's turn is settled, the source's
rotation increment is taken in that stretch's frame; across a ramp (a joint where ``R``
changes) the increment is taken in the frame after the ramp, since a joint's own bend belongs
to the part it turns. A short settled stretch right before a ramp belongs to the joint too.
The rotation reached at each vertex, ``G``, replaces ``R U R^T``: each triangle's gradient,
turned as ``R Q R^T``, is turned further by the change ``G (R U R^T)^T`` (the identity
wherever the two agree, as on a joint at or below the target's turn).

``docs/benchmarks.md`` ("Coordinate invariance") has the measurements behind the constants.
"""

from __future__ import annotations

import threading

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .local_frames import RotationField, corner_weights, diffusion_system, vertex_means
from .matrices_3x3 import polar_rotations, rotation_angles
from .sparse_factorization import FactorizedSPD

# The source's rotations are diffused over this share of the target frames' smoothing length:
# enough to drop a triangle's own wobble, little enough to keep a joint where it is.
SOURCE_SMOOTHING_SHARE = 0.5
# Degrees the target's turn changes per smoothing length above which a vertex lies on a ramp.
RAMP_DEGREES_PER_LENGTH = 5.0
# A settled stretch shorter than this many smoothing lengths just before a ramp joins the ramp.
JOINT_REACH = 1.5


class ChainedTurns:
    """The target's side of the chained turn, set up once per target and frames.

    Parameters
    ----------
    target_rest : (n, 3) float array
    triangles : (t, 3) int array
    edges : (e, 2) int array
        The mesh's edges (the tree grows along them).
    area : (t,) float array
        Each triangle's area on the target (0 for unusable triangles).
    laplacian : (n, n) sparse matrix
        The target's cotangent Laplacian.
    components : (int, (n,) int array)
        The number of connected parts and each vertex's part.
    vertex_used : (n,) bool array
        Vertices some face uses.
    frames : RotationField
        The target's turn from the source's rest (lengths are in units of its smoothing
        length).
    """

    def __init__(
        self,
        target_rest: np.ndarray,
        triangles: np.ndarray,
        edges: np.ndarray,
        area: np.ndarray,
        laplacian: sp.spmatrix,
        components: tuple[int, np.ndarray],
        vertex_used: np.ndarray,
        frames: RotationField,
    ) -> None:
        n = len(target_rest)
        self.n = n
        self.triangles = triangles
        self.frames = frames
        smoothing_length = frames.length
        self.vertex_used = vertex_used
        self.n_parts, self.part = components
        self.corner_weights = corner_weights(triangles, area, n)
        self.mass = np.asarray(self.corner_weights.sum(axis=1)).ravel()
        self.usable = area > 0
        lengths = np.linalg.norm(target_rest[edges[:, 0]] - target_rest[edges[:, 1]], axis=1)
        lengths = np.maximum(lengths, 1e-12 * max(smoothing_length, 1e-300))
        both = np.concatenate([edges, edges[:, ::-1]])
        self.graph = sp.csr_matrix((np.tile(lengths, 2), (both[:, 0], both[:, 1])), shape=(n, n))
        # How fast the target's turn changes at each vertex: its fastest edge.
        r = frames.vertex
        relative = np.einsum("eji,ejk->eik", r[edges[:, 0]], r[edges[:, 1]])
        rate = np.degrees(rotation_angles(relative)) * smoothing_length / lengths
        fastest = np.zeros(n)
        np.maximum.at(fastest, edges[:, 0], rate)
        np.maximum.at(fastest, edges[:, 1], rate)
        self.ramp = fastest >= RAMP_DEGREES_PER_LENGTH
        self._laplacian = laplacian
        self._diffusion: FactorizedSPD | None = None
        self._lumped: np.ndarray | None = None
        self._lock = threading.Lock()  # siblings of a Transfer share one

    def source_rotations(self, gradients: np.ndarray) -> np.ndarray:
        """The rotation at every vertex of the source's (t, 3, 3) gradients, diffused a little."""
        mean = vertex_means(self.corner_weights, self.mass, gradients)
        with self._lock:
            if self._diffusion is None:
                reach = SOURCE_SMOOTHING_SHARE * self.frames.length
                system, self._lumped = diffusion_system(self.mass, self._laplacian, reach)
                self._diffusion = FactorizedSPD(system)
        mean = self._diffusion.solve(self._lumped[:, None] * mean)
        u = polar_rotations(mean.reshape(self.n, 3, 3))
        u[self.mass <= 0] = np.eye(3)
        return u

    def turn_gradients(self, gradients: np.ndarray, static: np.ndarray) -> np.ndarray:
        """The (t, 3, 3) ``gradients`` (in the aligned source's axes) in the target's frames,
        their rotations chained from the vertices the source holds still (``static``)."""
        u = self.source_rotations(gradients)
        r = self.frames.vertex
        roots = self._roots(static, u)
        distance, predecessor = dijkstra(
            self.graph, indices=roots, min_only=True, return_predecessors=True
        )[:2]
        reached = np.isfinite(distance)
        distance = np.where(reached, distance, 0.0)
        is_root = predecessor < 0
        parent = np.where(is_root, np.arange(self.n), predecessor)
        depth = tree_depths(parent)
        # start: where each vertex's stretch begins (its composition goes from there);
        # ramp_start: for a vertex on a ramp, where the ramp (with its joint's reach) begins.
        start = np.arange(self.n)
        ramp_start = np.arange(self.n)
        g = np.empty_like(r)
        g[is_root] = r[is_root] @ u[is_root] @ np.transpose(r[is_root], (0, 2, 1))
        order = np.argsort(depth, kind="stable")
        bounds = np.searchsorted(depth[order], np.arange(1, depth.max(initial=0) + 2))
        reach = JOINT_REACH * self.frames.length
        for level in range(len(bounds) - 1):
            vs = order[bounds[level] : bounds[level + 1]]
            a = parent[vs]
            settled_parent = ~self.ramp[a]
            on_ramp = self.ramp[vs]
            # A ramp begins at its settled parent, or at the start of that parent's stretch
            # when the stretch is shorter than a joint's reach.
            short = distance[a] - distance[start[a]] < reach
            begins = np.where(short, start[a], a)
            ramp_start[vs] = np.where(settled_parent, begins, ramp_start[a])
            start[vs] = np.where(
                on_ramp, ramp_start[vs], np.where(settled_parent, start[a], ramp_start[a])
            )
            s = start[vs]
            step = np.einsum("vji,vjk->vik", u[s], u[vs])
            g[vs] = g[s] @ r[vs] @ step @ np.transpose(r[vs], (0, 2, 1))
        # What the chain changes at each vertex, against turning by the vertex's own frame:
        # g (r u r^T)^T, the identity wherever the two agree (a joint at or below the turn).
        change = g @ r @ np.transpose(u, (0, 2, 1)) @ np.transpose(r, (0, 2, 1))
        change[~reached | ~self.vertex_used] = np.eye(3)
        differs = np.linalg.norm((change - np.eye(3)).reshape(self.n, 9), axis=1) > 1e-7
        turned = self.frames.turn_gradients(gradients)
        tri = self.triangles[self.usable]
        where = np.flatnonzero(self.usable)[differs[tri].any(axis=1)]
        if len(where):
            corners = change[self.triangles[where]].sum(axis=1)
            turned[where] = polar_rotations(corners) @ turned[where]
        return turned

    def _roots(self, static: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Where the tree grows from: the vertices the source holds, and in each part holding
        none, the vertex the source turns least."""
        used = self.vertex_used
        roots = np.flatnonzero(static & used)
        held = np.zeros(self.n_parts, dtype=bool)
        held[self.part[roots]] = True
        if held.all():
            return roots
        angle = rotation_angles(u)
        extra = []
        for part in np.flatnonzero(~held):
            members = np.flatnonzero((self.part == part) & used)
            if len(members):
                extra.append(members[np.argmin(angle[members])])
        return np.concatenate([roots, np.array(extra, dtype=roots.dtype)])


def tree_depths(parent: np.ndarray) -> np.ndarray:
    """Number of steps from each vertex to its tree's root (``parent[root] == root``), by
    pointer jumping."""
    n = len(parent)
    jump = parent.copy()
    depth = (jump != np.arange(n)).astype(np.int64)
    while True:
        further = depth[jump]
        if not further.any():
            return depth
        depth = depth + further
        jump = jump[jump]
