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
        self.corner_weights, self.mass = corner_weights(triangles, area, n)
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

    def source_means(self, gradients: np.ndarray) -> np.ndarray:
        """The source's (t, 3, 3) gradients averaged at every vertex and diffused a little:
        (n, 9) rows whose polar factors are the source's rotations there."""
        mean = vertex_means(self.corner_weights, self.mass, gradients)
        with self._lock:
            if self._diffusion is None:
                reach = SOURCE_SMOOTHING_SHARE * self.frames.length
                system, self._lumped = diffusion_system(self.mass, self._laplacian, reach)
                self._diffusion = FactorizedSPD(system)
        return self._diffusion.solve(self._lumped[:, None] * mean)

    def turn_gradients(self, gradients: np.ndarray, static: np.ndarray) -> np.ndarray:
        """The (t, 3, 3) ``gradients`` (in the aligned source's axes) in the target's frames,
        their rotations chained from the vertices the source holds still (``static``)."""
        means = self.source_means(gradients)
        r = self.frames.vertex
        roots = self._roots(static, means)
        distance, predecessor = dijkstra(
            self.graph, indices=roots, min_only=True, return_predecessors=True
        )[:2]
        reached = np.isfinite(distance)
        distance = np.where(reached, distance, 0.0)
        parent = np.where(predecessor < 0, np.arange(self.n), predecessor)
        start = self._stretch_starts(parent, distance)
        # The source's rotation U is needed only where a stretch starts: along the stretch
        # from s to v the chain reaches G_v = G_s R_v U_s^T U_v R_v^T, and what it changes at
        # v, G_v (R_v U_v R_v^T)^T, is then G_s R_v U_s^T R_v^T (U_v drops out). At a vertex
        # that starts its own stretch (a root) the chain changes nothing.
        chained = start != np.arange(self.n)
        starts = np.unique(start[chained])
        u = np.zeros_like(r)
        u[starts] = polar_rotations(means[starts].reshape(-1, 3, 3))
        u[self.mass <= 0] = np.eye(3)
        g = np.empty_like(r)
        hops, _ = tree_depths(start)
        for hop in range(hops[starts].max(initial=-1) + 1):
            vs = starts[hops[starts] == hop]
            s = start[vs]
            if hop == 0:  # a root: its own turn
                g[vs] = r[vs] @ u[vs] @ np.transpose(r[vs], (0, 2, 1))
            else:
                step = np.einsum("vji,vjk->vik", u[s], u[vs])
                g[vs] = g[s] @ r[vs] @ step @ np.transpose(r[vs], (0, 2, 1))
        # What the chain changes at each vertex, against turning by the vertex's own frame:
        # the identity wherever the two agree (a joint at or below the turn).
        change = np.broadcast_to(np.eye(3), r.shape).copy()
        vs, s = np.flatnonzero(chained), start[chained]
        change[vs] = g[s] @ r[vs] @ np.transpose(u[s], (0, 2, 1)) @ np.transpose(r[vs], (0, 2, 1))
        change[~reached | ~self.vertex_used] = np.eye(3)
        differs = np.linalg.norm((change - np.eye(3)).reshape(self.n, 9), axis=1) > 1e-7
        turned = self.frames.turn_gradients(gradients)
        tri = self.triangles[self.usable]
        where = np.flatnonzero(self.usable)[differs[tri].any(axis=1)]
        if len(where):
            corners = change[self.triangles[where]].sum(axis=1)
            turned[where] = polar_rotations(corners) @ turned[where]
        return turned

    def _stretch_starts(self, parent: np.ndarray, distance: np.ndarray) -> np.ndarray:
        """Where each vertex's stretch begins: its composition goes from there.

        A vertex keeps its parent's start, but for the first vertex of a ramp below a settled
        stretch: that ramp starts at its settled parent, or at the start of that parent's
        stretch when the stretch is shorter than a joint's reach.
        """
        n = self.n
        own = np.arange(n)
        is_root = parent == own
        head = ~is_root & self.ramp & ~self.ramp[parent]
        # Each vertex's nearest head or root at or above it.
        _, link = tree_depths(np.where(is_root | head, own, parent))
        start = own.copy()
        heads = np.flatnonzero(head)
        # A head's start needs its parent's; heads are taken in order of the heads above them.
        above = np.where(is_root, own, link[parent])
        level = tree_depths(np.where(head | is_root, above, own))[0][heads]
        reach = JOINT_REACH * self.frames.length
        for depth in range(1, level.max(initial=0) + 1):
            h = heads[level == depth]
            a = parent[h]
            s = start[link[a]]
            start[h] = np.where(distance[a] - distance[s] < reach, s, a)
        return start[link]

    def _roots(self, static: np.ndarray, means: np.ndarray) -> np.ndarray:
        """Where the tree grows from: the vertices the source holds, and in each part holding
        none, the vertex the source turns least (``means`` from :meth:`source_means`)."""
        used = self.vertex_used
        roots = np.flatnonzero(static & used)
        held = np.zeros(self.n_parts, dtype=bool)
        held[self.part[roots]] = True
        if held.all():
            return roots
        members = np.flatnonzero(~held[self.part] & used)
        u = polar_rotations(means[members].reshape(-1, 3, 3))
        u[self.mass[members] <= 0] = np.eye(3)
        angle = rotation_angles(u)
        extra = []
        for part in np.unique(self.part[members]):
            mine = np.flatnonzero(self.part[members] == part)
            extra.append(members[mine[np.argmin(angle[mine])]])
        return np.concatenate([roots, np.array(extra, dtype=roots.dtype)])


def tree_depths(parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Number of steps from each vertex to its tree's root (``parent[root] == root``), and
    that root, by pointer jumping."""
    n = len(parent)
    jump = parent.copy()
    depth = (jump != np.arange(n)).astype(np.int64)
    while True:
        further = depth[jump]
        if not further.any():
            return depth, jump  # every jump has reached a root (depth 0)
        depth = depth + further
        jump = jump[jump]
