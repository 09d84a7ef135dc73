# SPDX-License-Identifier: GPL-3.0-or-later
"""First hit of many rays against a triangle mesh, vectorised over rays.

Used to build internal springs. Two exact searches, chosen per mesh by :func:`triangle_index`:

- a uniform grid of cells (a 3D-DDA, Amanatides and Woo 1987): each triangle is registered in
  every cell its box overlaps, and all rays walk their cells in lock-step, nearest first, each
  stopping at its first crossing. Cheapest when the triangles are of about one size, as on
  most meshes, since a ray tests only the few triangles of the cells it passes before its hit.
- a bounding-volume tree: the triangles sorted along a Morton curve of their box centres and
  grouped into leaves of a few, a complete binary tree of boxes over the leaves. All rays
  descend it together, level by level, keeping each node whose (slightly padded) box the ray's
  segment enters; at the leaves every remaining triangle is tested. It follows the triangles'
  own sizes, where a grid's cells have one: long thin triangles (the sides of a cylinder with
  many segments, the fan of a large n-gon) crowd hundreds into one cell or span thousands of
  cells each, which made a grid's cost grow with the square of the vertex count. Rays go
  through it in growing reaches (a few leaves' sizes first, then longer for the rays that met
  nothing), since a short segment enters far fewer boxes and most rays meet a wall soon.

Both are exact: every crossing is tested, the nearest one wins (the lowest triangle index among
equally near ones), so both give the same hits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The grid is used while a triangle is registered, on average, in a cell shared with at most
# this many others (what a ray tests per cell it passes), and in at most CELLS_PER_TRIANGLE
# cells on average (what the grid's memory grows with); past either, the tree.
CROWDED_CELL = 64
CELLS_PER_TRIANGLE = 32
LEAF_SIZE = 4  # triangles per leaf of the tree
# Rays are traced through the tree in batches of this many, so that the (ray, node) pairs a
# level holds stay within some tens of MB whatever the mesh.
RAY_BATCH = 4096
FAR = 1e300
# A tree's rays are traced out to this many typical leaf sizes first, and the rays that cross
# nothing there go on with a reach this many times longer, until the full distance: most rays
# of a mesh meet a wall within a few leaves, and a short segment enters far fewer boxes.
FIRST_REACH_LEAVES = 4.0
REACH_GROWTH = 8.0


@dataclass(frozen=True)
class RayHits:
    """Result of :func:`first_hits`: per ray the triangle hit (-1 for none) and the distance."""

    triangle: np.ndarray
    distance: np.ndarray


def triangle_index(positions: np.ndarray, faces: np.ndarray) -> TriangleGrid | TriangleTree:
    """The search structure :func:`first_hits` casts against: a grid unless it would crowd.

    Parameters
    ----------
    positions : (n, 3) float array
    faces : (t, 3) int array
    """
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    cells = _cell_layout(positions[faces])
    if cells.registrations <= CELLS_PER_TRIANGLE * max(len(faces), 1) and cells.numberable:
        grid = TriangleGrid(positions, faces, cells=cells)
        if grid.crowding <= CROWDED_CELL:
            return grid
    return TriangleTree(positions, faces)


@dataclass(frozen=True)
class _CellLayout:
    """Where a grid's cells lie and which of them each triangle's box overlaps."""

    size: float
    origin: np.ndarray  # (3,) corner of cell (0, 0, 0)
    first: np.ndarray  # (t, 3) each triangle's lowest cell
    span: np.ndarray  # (t, 3) cells its box spans per axis
    dims: np.ndarray  # (3,) cells per axis

    @property
    def registrations(self) -> float:
        """Cells registered over all triangles (a float: it may pass int64 on wild input)."""
        return float(self.span.prod(axis=1, dtype=np.float64).sum())

    @property
    def numberable(self) -> bool:
        """Whether every cell gets its own int64 key."""
        return float(np.prod(self.dims, dtype=np.float64)) < 2.0**62


def _cell_layout(corners: np.ndarray) -> _CellLayout:
    """Cubic cells over triangles' ``corners``, as large as their mean edge: smaller cells cost
    the rays more steps, larger ones more triangles per step (docs/benchmarks.md)."""
    sides = corners - np.roll(corners, 1, axis=1)
    h = max(float(np.linalg.norm(sides, axis=2).mean()) if len(sides) else 1.0, 1e-300)
    half = 1e-6 * h  # only guards against round-off on cell walls
    origin = corners.min(axis=(0, 1)) - h if len(corners) else np.zeros(3)
    lo = np.floor((corners.min(axis=1) - half - origin) / h).astype(np.int64)
    hi = np.floor((corners.max(axis=1) + half - origin) / h).astype(np.int64)
    return _CellLayout(h, origin, lo, hi - lo + 1, hi.max(axis=0, initial=0) + 2)


class TriangleGrid:
    """Sparse uniform grid over the triangles ``faces`` of ``positions``.

    Parameters
    ----------
    positions : (n, 3) float array
    faces : (t, 3) int array
    cells : _CellLayout, optional
        The layout already worked out (by :func:`triangle_index`).
    """

    def __init__(
        self,
        positions: np.ndarray,
        faces: np.ndarray,
        cells: _CellLayout | None = None,
    ) -> None:
        self.positions = np.asarray(positions, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        if cells is None:
            cells = _cell_layout(self.positions[self.faces])
        self.cell_size, self.origin, self.dims = cells.size, cells.origin, cells.dims
        lo, span = cells.first, cells.span
        count = span.prod(axis=1)
        tri = np.repeat(np.arange(len(self.faces)), count)
        local = np.arange(len(tri)) - np.repeat(np.cumsum(count) - count, count)
        sx, sy = span[tri, 0], span[tri, 1]
        cx = lo[tri, 0] + local % sx
        cy = lo[tri, 1] + (local // sx) % sy
        cz = lo[tri, 2] + local // (sx * sy)
        keys = self._key(cx, cy, cz)
        order = np.argsort(keys, kind="stable")
        self.cell_triangles = tri[order]
        self.cell_keys, self.cell_start, occupancy = np.unique(
            keys[order], return_index=True, return_counts=True
        )
        self.cell_end = self.cell_start + occupancy
        # The mean, over registrations, of the triangles sharing the cell.
        self.crowding = float((occupancy**2).sum() / max(occupancy.sum(), 1))

    def _key(self, cx: np.ndarray, cy: np.ndarray, cz: np.ndarray) -> np.ndarray:
        return cx + self.dims[0] * (cy + self.dims[1] * cz)

    def candidates_in(self, cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Triangles registered in each of the ``(k, 3)`` cells: ``(row, triangle)`` pairs."""
        if not len(self.cell_keys):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        inside = np.all((cell >= 0) & (cell < self.dims), axis=1)
        keys = np.where(inside, self._key(cell[:, 0], cell[:, 1], cell[:, 2]), -1)
        slot = np.minimum(np.searchsorted(self.cell_keys, keys), len(self.cell_keys) - 1)
        found = inside & (self.cell_keys[slot] == keys)
        start = np.where(found, self.cell_start[slot], 0)
        length = np.where(found, self.cell_end[slot] - start, 0)
        row = np.repeat(np.arange(len(cell)), length)
        offset = np.arange(len(row)) - np.repeat(np.cumsum(length) - length, length)
        return row, self.cell_triangles[np.repeat(start, length) + offset]


class TriangleTree:
    """Bounding-volume tree over the triangles ``faces`` of ``positions``.

    Parameters
    ----------
    positions : (n, 3) float array
    faces : (t, 3) int array
    """

    def __init__(self, positions: np.ndarray, faces: np.ndarray) -> None:
        self.positions = np.asarray(positions, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        corners = self.positions[self.faces]
        # Elementwise over the three corners: a reduction over a short middle axis is several
        # times slower in NumPy, and this is most of a tree's build.
        low = np.minimum(np.minimum(corners[:, 0], corners[:, 1]), corners[:, 2])
        high = np.maximum(np.maximum(corners[:, 0], corners[:, 1]), corners[:, 2])
        n_leaves = max(1, -(-len(self.faces) // LEAF_SIZE))
        self.depth = int(np.ceil(np.log2(n_leaves))) if n_leaves > 1 else 0
        slots = (2**self.depth) * LEAF_SIZE
        order = _morton_order(0.5 * (low + high))
        # Leaf k holds the triangles leaf_triangles[k] (-1 pads the last leaves).
        self.leaf_triangles = np.full(slots, -1, dtype=np.int64)
        self.leaf_triangles[: len(order)] = order
        self.leaf_triangles = self.leaf_triangles.reshape(-1, LEAF_SIZE)
        # Boxes are padded by a hair so that round-off never drops a crossing on a box's wall;
        # the exact test at the leaves decides.
        bottom, top = _column_bounds(self.positions)
        extent = float((top - bottom).max()) if len(self.positions) else 1.0
        biggest = float(np.maximum(np.abs(bottom), np.abs(top)).max(initial=0.0))
        pad = 1e-9 * max(extent, biggest, 1e-300)
        # The slots' boxes in leaf order; padding slots are empty boxes (low above high).
        low_slots = np.full((slots, 3), np.inf)
        high_slots = np.full((slots, 3), -np.inf)
        low_slots[: len(order)] = low[order]
        high_slots[: len(order)] = high[order]
        low_slots = low_slots.reshape(-1, LEAF_SIZE, 3)
        high_slots = high_slots.reshape(-1, LEAF_SIZE, 3)
        low, high = low_slots[:, 0], high_slots[:, 0]
        for slot in range(1, LEAF_SIZE):
            low = np.minimum(low, low_slots[:, slot])
            high = np.maximum(high, high_slots[:, slot])
        low, high = low - pad, high + pad
        # boxes[d] = (low, high), each (3, 2**d): the nodes of depth d, whose children are
        # nodes 2k and 2k + 1 of depth d + 1.
        levels = [(low.T, high.T)]
        for _ in range(self.depth):
            lo, hi = levels[0]
            levels.insert(
                0, (np.minimum(lo[:, 0::2], lo[:, 1::2]), np.maximum(hi[:, 0::2], hi[:, 1::2]))
            )
        # A box with nothing in it (leaves that pad the tree, and nodes above only those) is
        # moved out of every ray's reach: a point at FAR on each axis.
        self.boxes = []
        for lo, hi in levels:
            empty = lo[0] > hi[0]
            self.boxes.append((np.where(empty, FAR, lo), np.where(empty, FAR, hi)))
        lo, hi = levels[-1]
        filled_leaves = lo[0] <= hi[0]
        diagonals = np.linalg.norm((hi - lo)[:, filled_leaves], axis=0)
        # The typical leaf's size: where a tree's first reach starts.
        self.leaf_extent = float(np.median(diagonals)) if len(diagonals) else 0.0
        # Past the whole mesh's size a reach is as good as the full distance.
        self.extent = float(np.linalg.norm(top - bottom)) if len(self.faces) else 0.0
        self.edges = _edges_by_axis(corners)


def first_hits(
    index: TriangleGrid | TriangleTree,
    origins: np.ndarray,
    directions: np.ndarray,
    max_distance: float,
    ignore_vertex: np.ndarray | None = None,
) -> RayHits:
    """Nearest triangle crossed by each ray ``origins + t * directions``, ``0 < t <= max_distance``.

    Parameters
    ----------
    index : TriangleGrid or TriangleTree
        From :func:`triangle_index`.
    origins, directions : (r, 3) float arrays
        Directions must be unit length.
    max_distance : float
    ignore_vertex : (r,) int array, optional
        Triangles having this vertex as a corner are not hits for that ray (the ray's own
        vertex, so a ray cast from a mesh vertex does not hit its own fan).
    """
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    if isinstance(index, TriangleGrid):
        edges = _edges_by_axis(index.positions[index.faces])
        return RayHits(*_walk(index, edges, origins, directions, max_distance, ignore_vertex))
    n_rays = len(origins)
    best_tri = np.full(n_rays, -1, dtype=np.int64)
    best_t = np.full(n_rays, np.inf)
    # The nearest crossing within a reach is the nearest of all when there is one, so the
    # growing reaches find the hits one trace to max_distance would.
    pending = np.arange(n_rays)
    # At most a few reaches before the whole mesh's size, however small its leaves.
    first = max(FIRST_REACH_LEAVES * index.leaf_extent, index.extent / REACH_GROWTH**3)
    reach = min(max_distance, first) if first > 0 else max_distance
    while len(pending):
        for start in range(0, len(pending), RAY_BATCH):
            batch = pending[start : start + RAY_BATCH]
            own = None if ignore_vertex is None else ignore_vertex[batch]
            tri, t = _trace(index, index.edges, origins[batch], directions[batch], reach, own)
            best_tri[batch], best_t[batch] = tri, t
        if reach >= max_distance:
            break
        pending = pending[best_tri[pending] < 0]
        reach *= REACH_GROWTH
        if not reach > 0 or reach > index.extent:
            reach = max_distance
    return RayHits(best_tri, best_t)


def _walk(
    grid: TriangleGrid,
    edges: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    max_distance: float,
    own: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`first_hits` on a grid: every ray steps through its cells until its first hit."""
    n_rays = len(origins)
    best_t = np.full(n_rays, np.inf)
    best_tri = np.full(n_rays, -1, dtype=np.int64)
    h = grid.cell_size
    local = (origins - grid.origin) / h
    cell = np.floor(local).astype(np.int64)
    step = np.where(directions >= 0, 1, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(directions != 0, 1.0 / directions, np.inf)
        boundary = np.where(step > 0, cell + 1, cell)
        t_max = np.where(directions != 0, (boundary - local) * h * inv, np.inf)
        t_delta = np.where(directions != 0, h * np.abs(inv), np.inf)
    # The rays still walking, compacted as rays finish; origins and directions by axis, as
    # the crossing test reads them.
    ray_id = np.arange(n_rays)
    o, d = origins.T.copy(), directions.T.copy()
    while len(ray_id):
        which, tri = grid.candidates_in(cell)
        if own is not None:
            mine = np.any(grid.faces[tri] == own[which, None], axis=1)
            which, tri = which[~mine], tri[~mine]
        t = _crossing(o, d, edges, which, tri)
        ray = ray_id[which]
        ok = (t > 0) & (t <= max_distance) & (t <= best_t[ray])
        if ok.any():
            ray, tri, t = _nearest(ray[ok], tri[ok], t[ok])
            # A triangle spans several cells, so an equally near crossing can come back in a
            # later cell: the lowest triangle wins, as in the tree.
            better = (t < best_t[ray]) | (tri < best_tri[ray])
            best_t[ray[better]] = t[better]
            best_tri[ray[better]] = tri[better]
        # Step every ray into its next cell; it is finished once that cell starts beyond its
        # best hit, beyond max_distance, or outside the grid.
        axis = np.argmin(t_max, axis=1)
        rows = np.arange(len(ray_id))
        t_exit = t_max[rows, axis]
        cell[rows, axis] += step[rows, axis]
        t_max[rows, axis] += t_delta[rows, axis]
        inside = np.all((cell >= 0) & (cell < grid.dims), axis=1)
        going = (best_t[ray_id] >= t_exit) & (t_exit <= max_distance) & inside
        if not going.all():
            ray_id, cell, t_max = ray_id[going], cell[going], t_max[going]
            t_delta, step, o, d = t_delta[going], step[going], o[:, going], d[:, going]
            if own is not None:
                own = own[going]
    return best_tri, best_t


def _trace(
    tree: TriangleTree,
    edges: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    max_distance: float,
    own: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`first_hits` on a tree, for one batch of rays."""
    n_rays = len(origins)
    ray = np.arange(n_rays)
    node = np.zeros(n_rays, dtype=np.int64)
    # The slab test per axis: t = box * inverse - origin * inverse. A direction component of
    # zero is taken as a tiny one, so that it needs no case of its own (the ray is then inside
    # that slab for every t or for none, as it should be).
    inverse = (1.0 / np.where(directions == 0.0, 1e-30, directions)).T.copy()
    shift = origins.T * inverse
    # FAR boxes go to infinity, as they should (one errstate for the walk: entering one is
    # dearer than a level's arithmetic).
    with np.errstate(over="ignore"):
        for depth in range(tree.depth + 1):
            if depth:  # step into both children
                ray = np.repeat(ray, 2)
                children = np.empty(2 * len(node), dtype=np.int64)
                children[0::2] = 2 * node
                children[1::2] = children[0::2] + 1
                node = children
            low, high = tree.boxes[depth]
            t_near = np.zeros(len(ray))
            t_far = np.full(len(ray), max_distance)
            for axis in range(3):
                scale, offset = inverse[axis].take(ray), shift[axis].take(ray)
                t1 = low[axis].take(node) * scale - offset
                t2 = high[axis].take(node) * scale - offset
                np.maximum(t_near, np.minimum(t1, t2), out=t_near)
                np.minimum(t_far, np.maximum(t1, t2), out=t_far)
            enters = np.flatnonzero(t_near <= t_far)
            ray, node = ray.take(enters), node.take(enters)
    which = np.repeat(ray, LEAF_SIZE)
    tri = tree.leaf_triangles[node].ravel()
    keep = tri >= 0
    which, tri = which[keep], tri[keep]
    t = _crossing(np.ascontiguousarray(origins.T), directions.T.copy(), edges, which, tri)
    hit = (t > 0) & (t <= max_distance)
    which, tri, t = which[hit], tri[hit], t[hit]
    if own is not None:  # on the few crossings, not on every triangle tested
        mine = np.any(tree.faces[tri] == own[which, None], axis=1)
        which, tri, t = which[~mine], tri[~mine], t[~mine]
    best_tri = np.full(n_rays, -1, dtype=np.int64)
    best_t = np.full(n_rays, np.inf)
    which, tri, t = _nearest(which, tri, t)
    best_tri[which], best_t[which] = tri, t
    return best_tri, best_t


def _nearest(
    ray: np.ndarray, tri: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest of each ray's crossings ``(ray, tri, t)``, the lowest triangle among equally
    near ones: one ``(ray, tri, t)`` per ray that has any."""
    order = np.lexsort((tri, t, ray))
    ray, tri, t = ray[order], tri[order], t[order]
    first = np.ones(len(ray), dtype=bool)
    first[1:] = ray[1:] != ray[:-1]
    return ray[first], tri[first], t[first]


def _morton_order(points: np.ndarray) -> np.ndarray:
    """Indices of ``points`` sorted along a 3D Morton (Z-order) curve: near points stay near."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    low, high = _column_bounds(points)
    span = np.maximum(high - low, 1e-300)
    cells = np.clip(((points - low) / span * 2097151.0).astype(np.int64), 0, 2097151)
    code = np.zeros(len(points), dtype=np.int64)
    for axis in range(3):
        code |= _spread_bits(cells[:, axis]) << axis
    # Any order among equal codes will do: the hits do not depend on the tree's grouping.
    return np.argsort(code)


def _column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each column's least and greatest value of an (n, k) array, (0, k) giving infinities.

    Column by column: NumPy reduces the first axis of a C-ordered (n, 3) array some 20 times
    slower than a contiguous column."""
    columns = range(points.shape[1])
    if not len(points):
        return np.full(points.shape[1], np.inf), np.full(points.shape[1], -np.inf)
    low = np.array([points[:, k].min() for k in columns])
    high = np.array([points[:, k].max() for k in columns])
    return low, high


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """The 21 low bits of ``x``, two zero bits put after each (for interleaving three axes)."""
    x = x & 0x1FFFFF
    x = (x | (x << 32)) & 0x1F00000000FFFF
    x = (x | (x << 16)) & 0x1F0000FF0000FF
    x = (x | (x << 8)) & 0x100F00F00F00F00F
    x = (x | (x << 4)) & 0x10C30C30C30C30C3
    x = (x | (x << 2)) & 0x1249249249249249
    return x


def _edges_by_axis(corners: np.ndarray) -> np.ndarray:
    """(9, t) each triangle's first corner and its two edges from it, coordinate by coordinate
    (x, y, z of the corner, of ``p1 - p0``, of ``p2 - p0``): what every crossing test reads,
    in rows that gather and compute about twice as fast as columns of (t, 3) arrays."""
    first = corners[:, 0]
    return np.concatenate([first.T, (corners[:, 1] - first).T, (corners[:, 2] - first).T])


def _crossing(
    origins: np.ndarray, directions: np.ndarray, edges: np.ndarray, ray: np.ndarray, tri: np.ndarray
) -> np.ndarray:
    """Ray parameter of the crossing of ray ``ray[k]`` with triangle ``tri[k]`` (Moller-Trumbore),
    -1 where it misses. ``origins`` and ``directions`` are (3, r), ``edges`` from
    :func:`_edges_by_axis`."""
    # ``take``, not fancy indexing: the same gather at a fraction of the time.
    vx, vy, vz, ax, ay, az, bx, by, bz = edges.take(tri, axis=1)
    ox, oy, oz = origins.take(ray, axis=1)
    ox, oy, oz = ox - vx, oy - vy, oz - vz
    dx, dy, dz = directions.take(ray, axis=1)
    px, py, pz = dy * bz - dz * by, dz * bx - dx * bz, dx * by - dy * bx
    det = ax * px + ay * py + az * pz
    ok = np.abs(det) > 1e-30
    inv = 1.0 / np.where(ok, det, 1.0)
    u = (ox * px + oy * py + oz * pz) * inv
    qx, qy, qz = oy * az - oz * ay, oz * ax - ox * az, ox * ay - oy * ax
    v = (dx * qx + dy * qy + dz * qz) * inv
    t = (bx * qx + by * qy + bz * qz) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    return np.where(hit, t, -1.0)
