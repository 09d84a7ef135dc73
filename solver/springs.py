# SPDX-License-Identifier: GPL-3.0-or-later
"""The spring network of a mesh: which vertex pairs are joined by a spring, and of what kind.

Four kinds, built from connectivity (and, for internal springs, the target's shape):

``EDGE``
    One spring on every polygon edge (the structure springs of Ma et al. 2012).
``SHEAR``
    The diagonals of quads; for n-gons the diagonals of a fan triangulation and the spring
    across each of them, so an n-gon cannot shear or fold in its own plane for free.
``BEND``
    Across every interior edge, springs joining the second neighbours through the edge: in each
    of the two faces take the corner next to each end of the edge, and join the corners next to
    the same end. Between triangles this is the classic spring between the two opposite
    vertices; between quads it is the skip-one spring along each grid line through the edge
    (Choi and Ko 2002, which Ma et al. 2012 build on: "bending springs connect a vertex to its
    second neighbours"). Edges shared by more than two faces get the springs of every pair.
``INTERNAL``
    Struts through the volume that keep a closed surface from collapsing or denting inwards.
    Ma et al. 2012 add internal springs for this; the paper's construction could not be read
    beyond its abstract and the start of its section 3.1 here, so ours follows the common
    construction used by cloth solvers (Blender's cloth "internal springs" among them): from
    every vertex a ray is cast along the inward vertex normal; if its first hit is the inside
    of the same part, within ``max_length`` and facing the ray within ``max_angle``, the
    vertex is joined to the hit triangle's corner nearest the hit. Rays that leave an open
    surface, or first meet another part (an eyeball inside a head), make no spring. Large
    n-gons are cut into compact triangles for the casting (:func:`casting_triangles`), so that
    they cost what their corners cost.

Pairs are merged: a pair reached twice keeps one spring, of the first kind in the list above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh_geometry import triangle_normals, vertex_normals
from .mesh_topology import PolygonMesh
from .ray_casting import TriangleGrid, TriangleTree, first_hits, triangle_index

EDGE, SHEAR, BEND, INTERNAL = 0, 1, 2, 3
KIND_NAMES = ("edge", "shear", "bend", "internal")


@dataclass(frozen=True)
class SpringNetwork:
    """Springs of one mesh.

    Attributes
    ----------
    pairs : (s, 2) int64 array
        Vertex pairs, ``pairs[:, 0] < pairs[:, 1]``, no pair twice.
    kinds : (s,) int8 array
        ``EDGE``, ``SHEAR``, ``BEND`` or ``INTERNAL`` for each spring.
    """

    pairs: np.ndarray
    kinds: np.ndarray

    def __len__(self) -> int:
        return len(self.pairs)

    def counts(self) -> dict[str, int]:
        """Number of springs of each kind, by name."""
        c = np.bincount(self.kinds, minlength=len(KIND_NAMES))
        return {name: int(c[i]) for i, name in enumerate(KIND_NAMES)}

    def subset(self, keep: np.ndarray) -> SpringNetwork:
        return SpringNetwork(self.pairs[keep], self.kinds[keep])


def merge_springs(groups: list[tuple[np.ndarray, int]]) -> SpringNetwork:
    """Merge ``(pairs, kind)`` groups; a duplicate pair keeps the smallest kind."""
    pairs = np.concatenate([np.asarray(p, dtype=np.int64).reshape(-1, 2) for p, _ in groups])
    kinds = np.concatenate([np.full(len(p), k, dtype=np.int8) for p, k in groups])
    low, high = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    pairs = np.stack([low, high], axis=1)
    ok = low != high
    pairs, kinds = pairs[ok], kinds[ok]
    n = int(pairs.max()) + 1 if len(pairs) else 1
    # One int64 key per pair, with the kind in the lowest digits: sorting keys puts each
    # pair's smallest kind first.
    keys = (pairs[:, 0] * n + pairs[:, 1]) * 4 + kinds
    keys = np.sort(keys)
    pair_keys = keys // 4
    first = np.ones(len(keys), dtype=bool)
    first[1:] = pair_keys[1:] != pair_keys[:-1]
    pair_keys = pair_keys[first]
    merged = np.stack([pair_keys // n, pair_keys % n], axis=1)
    return SpringNetwork(merged, (keys[first] % 4).astype(np.int8))


def shear_pairs(mesh: PolygonMesh) -> np.ndarray:
    """Fan diagonals of every polygon with 4+ corners, and the pair across each diagonal."""
    big = np.flatnonzero(mesh.sizes >= 4)
    n_diag = mesh.sizes[big] - 3
    poly = np.repeat(big, n_diag)
    j = np.arange(len(poly)) - np.repeat(np.cumsum(n_diag) - n_diag, n_diag) + 2
    base = mesh.offsets[:-1][poly]
    c = mesh.indices
    diagonals = np.stack([c[base], c[base + j]], axis=1)
    across = np.stack([c[base + j - 1], c[base + j + 1]], axis=1)
    return np.concatenate([diagonals, across])


def bending_pairs(mesh: PolygonMesh) -> np.ndarray:
    """Second-neighbour springs across every edge shared by two or more polygons."""
    a = mesh.indices
    b = mesh.corner_shift(1)
    before_a = mesh.corner_shift(-1)  # corner next to a, other than b
    after_b = mesh.corner_shift(2)  # corner next to b, other than a
    a_is_low = a < b
    next_to_low = np.where(a_is_low, before_a, after_b)
    next_to_high = np.where(a_is_low, after_b, before_a)
    edge = mesh.occurrence_edge
    order = np.argsort(edge, kind="stable")
    count = mesh.edge_face_count
    start = np.concatenate([[0], np.cumsum(count)])[:-1]
    pairs = []
    two = np.flatnonzero(count == 2)
    o1, o2 = order[start[two]], order[start[two] + 1]
    pairs.append(np.stack([next_to_low[o1], next_to_low[o2]], axis=1))
    pairs.append(np.stack([next_to_high[o1], next_to_high[o2]], axis=1))
    for e in np.flatnonzero(count > 2):  # non-manifold edges are rare: a plain loop is fine
        occ = order[start[e] : start[e] + count[e]]
        for i in range(len(occ)):
            for k in range(i + 1, len(occ)):
                pairs.append([[next_to_low[occ[i]], next_to_low[occ[k]]]])
                pairs.append([[next_to_high[occ[i]], next_to_high[occ[k]]]])
    return np.concatenate([np.asarray(p, dtype=np.int64).reshape(-1, 2) for p in pairs])


def casting_triangles(mesh: PolygonMesh) -> np.ndarray:
    """The triangles rays are cast against: the mesh's own fan for triangles and quads, and for
    larger polygons a triangulation by halving that keeps their triangles compact.

    A fan of an n-gon is n - 2 slivers that all reach across it from one corner, so a ray
    meeting the polygon lies within the box of some n / 2 of them and each must be tested.
    Halving joins every second corner, then every second of those, and so on: triangles of
    size 2, 4, 8 ... edges, of which a ray's point lies within the boxes of a few per size.
    """
    small = mesh.sizes[mesh.triangle_polygon] <= 4
    triangles = [mesh.triangles[small]]
    for size in np.unique(mesh.sizes[mesh.sizes > 4]):
        start = mesh.offsets[:-1][mesh.sizes == size]
        rings = mesh.indices[start[:, None] + np.arange(size)]  # (polygons, corners)
        while rings.shape[1] > 3:
            k = rings.shape[1]
            a = np.arange(k // 2) * 2
            triangles.append(np.stack([rings[:, a], rings[:, a + 1], rings[:, (a + 2) % k]], -1))
            rings = rings[:, ::2] if k % 2 == 0 else np.hstack([rings[:, :-1:2], rings[:, -1:]])
        if rings.shape[1] == 3:
            triangles.append(rings[:, None, :])
    return np.concatenate([t.reshape(-1, 3) for t in triangles]).astype(mesh.triangles.dtype)


def internal_pairs(
    mesh: PolygonMesh,
    positions: np.ndarray,
    max_length: float | None = None,
    max_angle_degrees: float = 60.0,
    cast_on: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Internal struts: each vertex to the far wall its inward normal ray reaches first.

    Parameters
    ----------
    mesh : PolygonMesh
    positions : (n, 3) float array
        The shape the struts are cast in (the target reference).
    max_length : float, optional
        Longest strut; defaults to the bounding-box diagonal.
    max_angle_degrees : float
        Largest angle between the ray and the normal of the wall it meets.
    cast_on : (vertices, triangles), optional
        A coarser version of the mesh (a subset of its vertices, and triangles indexing that
        subset). Casting a ray from every vertex of a fine mesh costs about n^1.5; instead,
        rays are cast on the coarse mesh, which measures the local
        thickness, and every fine vertex then gets its strut to the fine vertex nearest to
        the point that thickness away along its inward normal (two k-d tree queries). A
        strut is kept only if that partner faces back (its normal within ``max_angle`` of
        opposite) and lies close to the expected point. Sparse struts (only between coarse
        vertices) were measured and rejected: the skin between them dents, and a bent tube
        needed several times the iterations and landed farther from its reference
        (docs/benchmarks.md, "Internal springs").
    """
    positions = np.asarray(positions, dtype=np.float64)
    diagonal = float(np.linalg.norm(positions.max(0) - positions.min(0)))
    limit = diagonal if max_length is None else min(max_length, diagonal)
    cos_limit = np.cos(np.radians(max_angle_degrees))
    if cast_on is None:
        pairs, _ = _cast_struts(
            mesh,
            positions,
            np.arange(len(positions)),
            mesh.triangles,
            limit,
            cos_limit,
            walls=casting_triangles(mesh),
        )
    else:
        coarse, length = _cast_struts(mesh, positions, cast_on[0], cast_on[1], limit, cos_limit)
        pairs = _spread_struts(mesh, positions, coarse[:, 0], length, cos_limit)
    # A strut to a direct neighbour adds nothing the surface springs do not already hold.
    return pairs[~mesh.has_edge(pairs[:, 0], pairs[:, 1]) & (pairs[:, 0] != pairs[:, 1])]


def _inward_normals(
    mesh: PolygonMesh,
    positions: np.ndarray,
    vertex_ids: np.ndarray,
    tris: np.ndarray,
    face: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Inward unit normals of ``vertex_ids`` over ``tris``, and where a part is inside out.

    Closed parts with negative signed volume have outward-facing triangles pointing in: their
    rays are flipped so that they still go into the volume. ``face`` is
    :func:`triangle_normals` of ``(positions[vertex_ids], tris)``, when the caller has it.
    """
    n_parts, part_of = mesh.components
    pts = positions[vertex_ids]
    if face is None:
        face = triangle_normals(pts, tris)
    inward = -vertex_normals(pts, tris, face)
    boundary = mesh.edges[mesh.edge_face_count == 1]
    open_part = np.zeros(n_parts, dtype=bool)
    open_part[part_of[boundary[:, 0]]] = True
    part = part_of[vertex_ids]
    signed_volume = np.bincount(
        part[tris[:, 0]], weights=np.einsum("ij,ij->i", pts[tris[:, 0]], face), minlength=n_parts
    )
    flip = (~open_part) & (signed_volume < 0)
    inward[flip[part]] *= -1.0
    return inward, flip


def _cast_struts(
    mesh: PolygonMesh,
    positions: np.ndarray,
    vertex_ids: np.ndarray,
    tris: np.ndarray,
    limit: float,
    cos_limit: float,
    walls: np.ndarray | None = None,
    index: TriangleGrid | TriangleTree | None = None,
    rays_from: np.ndarray | None = None,
    normals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact struts by ray casting over ``(positions[vertex_ids], tris)``: pairs, lengths.

    The rays leave along the vertex normals of ``tris``; they are cast against ``walls``, other
    triangles of the same surface (``tris`` themselves by default), through ``index`` when one
    is given (:func:`~solver.ray_casting.triangle_index` of those walls). ``rays_from`` (rows
    of ``vertex_ids``) limits the rays to those vertices; every used vertex casts by default.
    ``normals`` are :func:`_inward_normals` of ``(vertex_ids, tris)`` and the walls' normals,
    when the caller keeps them.
    """
    _, part_of = mesh.components
    pts = positions[vertex_ids]
    part = part_of[vertex_ids]
    walls = tris if walls is None else walls
    if normals is None:
        inward, flip = _inward_normals(mesh, positions, vertex_ids, tris)
        normals = inward, flip, triangle_normals(pts, walls)
    inward, flip, face = normals
    used = np.zeros(len(pts), dtype=bool)
    used[walls.ravel()] = True
    casting = used & (np.linalg.norm(inward, axis=1) > 0)
    if rays_from is not None:
        chosen = np.zeros(len(pts), dtype=bool)
        chosen[rays_from] = True
        casting &= chosen
    rays = np.flatnonzero(casting)
    if len(rays) == 0 or limit <= 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    if index is None:
        index = triangle_index(pts, walls)
    hits = first_hits(index, pts[rays], inward[rays], limit, ignore_vertex=rays)
    ok = hits.triangle >= 0
    rays, tri, dist = rays[ok], hits.triangle[ok], hits.distance[ok]
    unit_face = face[tri] / np.maximum(np.linalg.norm(face[tri], axis=1), 1e-300)[:, None]
    facing = np.einsum("ij,ij->i", unit_face, inward[rays])
    facing[flip[part[rays]]] *= -1.0  # flipped parts have flipped face normals too
    ok = (facing >= cos_limit) & (part[walls[tri, 0]] == part[rays])
    rays, tri, dist = rays[ok], tri[ok], dist[ok]
    hit_point = pts[rays] + dist[:, None] * inward[rays]
    gap = np.linalg.norm(pts[walls[tri]] - hit_point[:, None, :], axis=2)
    partner = walls[tri, np.argmin(gap, axis=1)]
    return vertex_ids[np.stack([rays, partner], axis=1)], dist


def _spread_struts(
    mesh: PolygonMesh,
    positions: np.ndarray,
    origins: np.ndarray,
    thickness: np.ndarray,
    cos_limit: float,
) -> np.ndarray:
    """One strut per fine vertex, guided by the thickness measured at nearby ``origins``."""
    from scipy.spatial import cKDTree

    _, part = mesh.components
    used = np.flatnonzero(mesh.vertex_used)
    if len(origins) == 0 or len(used) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    inward_all, _ = _inward_normals(mesh, positions, np.arange(len(positions)), mesh.triangles)
    pts = positions[used]
    inward = inward_all[used]
    # Thickness of the nearest measured strut of the same part.
    near_dist, near = cKDTree(positions[origins]).query(pts)
    spacing = np.median(cKDTree(positions[origins]).query(positions[origins], k=2)[0][:, 1])
    ok = (near_dist <= 3.0 * spacing) & (part[origins[near]] == part[used])
    expected = pts + thickness[near][:, None] * inward
    gap, partner_row = cKDTree(pts).query(expected)
    partner = used[partner_row]
    facing = -np.einsum("ij,ij->i", inward, inward_all[partner])
    ok &= (gap <= 0.25 * thickness[near] + spacing) & (facing >= cos_limit)
    ok &= part[partner] == part[used]
    return np.stack([used[ok], partner[ok]], axis=1)


def build_springs(
    mesh: PolygonMesh,
    positions: np.ndarray | None = None,
    bending: bool = True,
    internal: bool = True,
    internal_max_length: float | None = None,
    internal_cast_on: tuple[np.ndarray, np.ndarray] | None = None,
) -> SpringNetwork:
    """All springs of ``mesh``; ``positions`` (the target reference) is needed for internal ones.

    ``internal_cast_on`` is passed to :func:`internal_pairs` as ``cast_on``.
    """
    groups = [(mesh.edges, EDGE), (shear_pairs(mesh), SHEAR)]
    if bending:
        groups.append((bending_pairs(mesh), BEND))
    if internal:
        if positions is None:
            raise ValueError("internal springs need positions to cast rays in")
        struts = internal_pairs(mesh, positions, internal_max_length, cast_on=internal_cast_on)
        groups.append((struts, INTERNAL))
    return merge_springs(groups)


class TargetSprings:
    """The springs of one target, built as the solves need them.

    The surface springs (edges, shear, bending) of the whole mesh are found once; struts are
    cast from the vertices a solve frees, one ray per vertex on the fine mesh, and remembered
    per vertex, so that an equilibrium over part of the mesh pays only for its own rays.
    :meth:`whole` is the network of every vertex as :func:`build_springs` makes it (struts
    cast on ``cast_on``, a coarse level, on large meshes).

    Parameters
    ----------
    mesh : PolygonMesh
    positions : (n, 3) float array
        The target reference, where struts are cast.
    bending, internal : bool
        Which kinds the networks hold.
    cast_on : (vertices, triangles), optional
        The coarse level :meth:`whole` casts its struts on.
    """

    def __init__(
        self,
        mesh: PolygonMesh,
        positions: np.ndarray,
        bending: bool = True,
        internal: bool = True,
        cast_on: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.mesh = mesh
        self.positions = np.asarray(positions, dtype=np.float64)
        self.bending = bending
        self.internal = internal
        self.cast_on = cast_on
        self._surface: SpringNetwork | None = None
        self._by_vertex: sp.csr_matrix | None = None  # vertex -> its surface springs
        # Set once a pair has solved a shape: further shapes are coming, and gathering from
        # the whole mesh's surface springs, made once, costs them less than their own.
        self.whole_surface_wanted = False
        self._whole: SpringNetwork | None = None
        self._casting: tuple[np.ndarray, TriangleTree, tuple] | None = None
        # Per vertex: its strut's other end, -1 for none, -2 while not cast yet.
        self._partner = np.full(mesh.n_vertices, -2, dtype=np.int64)

    @property
    def surface(self) -> SpringNetwork:
        """Edge, shear and (if ``bending``) bending springs of the whole mesh."""
        if self._surface is None:
            self._surface = self._surface_of(self.mesh)
        return self._surface

    def _surface_of(self, mesh: PolygonMesh) -> SpringNetwork:
        groups = [(mesh.edges, EDGE), (shear_pairs(mesh), SHEAR)]
        if self.bending:
            groups.append((bending_pairs(mesh), BEND))
        return merge_springs(groups)

    def _surface_near(self, free: np.ndarray) -> SpringNetwork:
        """The surface springs with an end among the ``free`` vertices, made from the polygons
        that can hold one: those with a free corner, and those sharing an edge with them
        (across which the bending springs reach). The same springs, in the same order, as the
        whole mesh's that touch a free vertex."""
        mesh = self.mesh
        corner_free = free[mesh.indices]
        near = np.zeros(mesh.n_polygons, dtype=bool)
        near[mesh.corner_polygon[corner_free]] = True
        edges = np.zeros(len(mesh.edges), dtype=bool)
        edges[mesh.occurrence_edge[near[mesh.corner_polygon]]] = True
        near[mesh.corner_polygon[edges[mesh.occurrence_edge]]] = True
        corners = near[mesh.corner_polygon]
        part = PolygonMesh(mesh.n_vertices, mesh.sizes[near], mesh.indices[corners])
        springs = self._surface_of(part)
        a, b = springs.pairs[:, 0], springs.pairs[:, 1]
        return springs.subset(free[a] | free[b])

    def whole(self) -> SpringNetwork:
        """Every spring of the mesh (:func:`build_springs`)."""
        if self._whole is None:
            self._whole = build_springs(
                self.mesh,
                self.positions,
                bending=self.bending,
                internal=self.internal,
                internal_cast_on=self.cast_on,
            )
        return self._whole

    @property
    def has_whole_surface(self) -> bool:
        """Whether :attr:`surface`, every surface spring of the mesh, has been made."""
        return self._surface is not None

    @property
    def has_casting_walls(self) -> bool:
        """Whether :meth:`casting_walls` has been made."""
        return self._casting is not None

    def casting_walls(self) -> tuple[np.ndarray, TriangleTree, tuple]:
        """What every region's rays are cast against, made on first use and kept: the walls
        (:func:`casting_triangles`), their tree, and the vertices' inward normals with the
        walls' normals. None of it depends on a shape."""
        if self._casting is None:
            walls = casting_triangles(self.mesh)
            # The tree, not the grid, whatever the crowding: a region's few hundred rays cost
            # less through it, and so does building it (bench/bench_strut_casting.py times both
            # on whole meshes; both find the same hits).
            index = TriangleTree(self.positions, walls)
            triangles = self.mesh.triangles
            face = triangle_normals(self.positions, triangles)
            inward, flip = _inward_normals(
                self.mesh, self.positions, np.arange(self.mesh.n_vertices), triangles, face
            )
            # Without polygons of over four corners the walls are the mesh's own triangles.
            if not np.array_equal(walls, triangles):
                face = triangle_normals(self.positions, walls)
            self._casting = walls, index, (inward, flip, face)
        return self._casting

    def struts_from(self, vertices: np.ndarray) -> np.ndarray:
        """(k, 2) struts cast from ``vertices`` (indices), each to the far wall its inward
        normal meets (the rules of :func:`internal_pairs`), cast once per vertex."""
        vertices = np.unique(np.asarray(vertices, dtype=np.int64))
        new = vertices[self._partner[vertices] == -2]
        if len(new):
            self._partner[new] = -1
            walls, index, normals = self.casting_walls()
            pairs, _ = _cast_struts(
                self.mesh,
                self.positions,
                np.arange(self.mesh.n_vertices),
                self.mesh.triangles,
                index.extent,  # the mesh's diagonal, as internal_pairs' longest strut
                np.cos(np.radians(60.0)),
                walls=walls,
                index=index,
                rays_from=new,
                normals=normals,
            )
            keep = ~self.mesh.has_edge(pairs[:, 0], pairs[:, 1]) & (pairs[:, 0] != pairs[:, 1])
            self._partner[pairs[keep, 0]] = pairs[keep, 1]
        partner = self._partner[vertices]
        has = partner >= 0
        return np.stack([vertices[has], partner[has]], axis=1)

    def felt_by(self, springs: SpringNetwork, free: np.ndarray) -> np.ndarray:
        """Which of ``springs`` (those :meth:`around` gave for some vertices, a superset of
        ``free``) a solve over the ``free`` vertices alone feels: the surface springs with an
        end among them, and the struts cast from them. The same springs, in the same order, as
        ``around(free)``, without gathering them again."""
        a, b = springs.pairs[:, 0], springs.pairs[:, 1]
        felt = free[a] | free[b]
        strut = springs.kinds == INTERNAL
        if strut.any():
            # A strut is felt only from the vertex it was cast from (its partner).
            sa, sb = a[strut], b[strut]
            partner = self._partner
            felt[strut] = (free[sa] & (partner[sa] == sb)) | (free[sb] & (partner[sb] == sa))
        return felt

    def surface_by_vertex(self) -> tuple[SpringNetwork, sp.csr_matrix]:
        """:attr:`surface`, and each vertex's surface springs (a vertex-by-spring matrix),
        made on first use and kept: what :meth:`around` gathers from."""
        surface = self.surface
        if self._by_vertex is None:
            s = len(surface.pairs)
            self._by_vertex = sp.csr_matrix(
                (
                    np.ones(2 * s, dtype=np.int8),
                    (surface.pairs.ravel(), np.repeat(np.arange(s), 2)),
                ),
                shape=(self.mesh.n_vertices, s),
            )
        return surface, self._by_vertex

    def around(self, free: np.ndarray) -> SpringNetwork:
        """The springs a solve over the ``free`` vertices (bool per vertex) feels: the surface
        springs with an end among them and the struts cast from them."""
        vertices = np.flatnonzero(free)
        if self._surface is None and not self.whole_surface_wanted:
            # A pair's first solve takes its region's springs alone (a key from scratch pays
            # for no more); later ones gather from the whole mesh's, made once.
            near = self._surface_near(np.asarray(free, dtype=bool))
            pairs, kinds = near.pairs, near.kinds
        else:
            surface, by_vertex = self.surface_by_vertex()
            # The springs of each free vertex: its row of ``by_vertex``, gathered at once.
            starts = by_vertex.indptr[vertices]
            lengths = by_vertex.indptr[vertices + 1] - starts
            offsets = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
            touching = np.unique(by_vertex.indices[offsets + np.arange(int(lengths.sum()))])
            pairs, kinds = surface.pairs[touching], surface.kinds[touching]
        groups = [(pairs[kinds == k], k) for k in (EDGE, SHEAR, BEND)]
        if self.internal:
            groups.append((self.struts_from(vertices), INTERNAL))
        return merge_springs(groups)
