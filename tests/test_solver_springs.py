# SPDX-License-Identifier: GPL-3.0-or-later
"""Spring network construction: which pairs get springs, merging, awkward topology."""

import numpy as np
import pytest
from procedural_meshes import icosphere, ngon_cylinder, tube

from solver import ray_casting
from solver.mesh_hierarchy import build_hierarchy
from solver.mesh_topology import Polygons, polygon_mesh
from solver.spring_energy import FreeLayout, TriangleBlocks
from solver.springs import (
    BEND,
    EDGE,
    INTERNAL,
    SHEAR,
    TargetSprings,
    build_springs,
    internal_pairs,
)


def pair_set(network, kind):
    return {tuple(p) for p in network.pairs[network.kinds == kind]}


def test_two_triangles_get_one_bending_spring_between_the_opposite_vertices():
    mesh = polygon_mesh(np.array([[0, 1, 2], [2, 1, 3]]), 4)
    net = build_springs(mesh, internal=False)
    assert pair_set(net, EDGE) == {(0, 1), (1, 2), (0, 2), (1, 3), (2, 3)}
    assert pair_set(net, BEND) == {(0, 3)}
    assert pair_set(net, SHEAR) == set()


def test_quads_get_both_diagonals_and_skip_one_springs_along_grid_lines():
    # 3 x 2 grid of vertices, two quads side by side sharing edge 1-4.
    #  3 - 4 - 5
    #  |   |   |
    #  0 - 1 - 2
    mesh = polygon_mesh(np.array([[0, 1, 4, 3], [1, 2, 5, 4]]), 6)
    net = build_springs(mesh, internal=False)
    assert pair_set(net, SHEAR) == {(0, 4), (1, 3), (1, 5), (2, 4)}
    assert pair_set(net, BEND) == {(0, 2), (3, 5)}


def test_pairs_reached_twice_are_merged_keeping_the_stronger_kind():
    # In a quad-triangle mix the diagonal 0-2 of the quad is also an edge of a triangle.
    mesh = polygon_mesh([[0, 1, 2, 3], [0, 2, 4]], 5)
    net = build_springs(mesh, internal=False)
    keys = [tuple(p) for p in net.pairs]
    assert len(keys) == len(set(keys))
    assert (0, 2) in pair_set(net, EDGE)
    assert (0, 2) not in pair_set(net, SHEAR)


def test_edge_shared_by_three_faces_gets_springs_between_every_pair_of_faces():
    mesh = polygon_mesh(np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]), 5)
    assert mesh.n_nonmanifold_edges == 1
    net = build_springs(mesh, internal=False)
    assert pair_set(net, BEND) == {(2, 3), (2, 4), (3, 4)}


def test_loose_vertices_and_degenerate_polygons_are_handled():
    mesh = polygon_mesh([[0, 1, 2], [2, 2, 3], [0, 1, 1, 0]], 6)  # 4, 5 loose; two degenerate
    assert mesh.n_degenerate == 2
    assert not mesh.vertex_used[[3, 4, 5]].any()
    net = build_springs(mesh, internal=False)
    assert set(net.pairs.ravel()) <= {0, 1, 2}


def test_internal_springs_cross_a_closed_sphere_and_not_an_open_sheet():
    v, f = icosphere(3)
    mesh = polygon_mesh(f, len(v))
    struts = internal_pairs(mesh, v)
    assert len(struts) > 0.9 * len(v)
    length = np.linalg.norm(v[struts[:, 0]] - v[struts[:, 1]], axis=1)
    assert np.all(length > 1.9)  # through the centre of a unit sphere: nearly antipodal
    open_half = f[np.all(v[f][:, :, 2] > 0.3, axis=1)]
    sheet = polygon_mesh(open_half, len(v))
    assert len(internal_pairs(sheet, v)) == 0


def test_inside_out_parts_still_cast_struts_inwards():
    v, f = icosphere(2)
    mesh = polygon_mesh(f[:, ::-1].copy(), len(v))
    struts = internal_pairs(mesh, v)
    length = np.linalg.norm(v[struts[:, 0]] - v[struts[:, 1]], axis=1)
    assert len(struts) > 0.9 * len(v) and np.all(length > 1.8)


def test_struts_never_join_separate_parts():
    a, fa = icosphere(2)
    b = a * 0.3  # a small sphere inside the big one: rays from the big one meet it first
    v = np.vstack([a, b])
    f = np.vstack([fa, fa + len(a)])
    mesh = polygon_mesh(f, len(v))
    struts = internal_pairs(mesh, v)
    _, part = mesh.components
    assert np.all(part[struts[:, 0]] == part[struts[:, 1]])


@pytest.mark.parametrize(
    "shape", ["cylinder with 40-gon caps", "inside-out sphere", "nested spheres"]
)
def test_struts_cast_a_region_at_a_time_are_those_cast_from_every_vertex_at_once(shape):
    # A region's struts go through walls, a tree and normals made once and kept.
    if shape == "cylinder with 40-gon caps":
        v, faces = ngon_cylinder(40)
        mesh = polygon_mesh(faces, len(v))
    elif shape == "inside-out sphere":
        v, f = icosphere(2)
        mesh = polygon_mesh(f[:, ::-1].copy(), len(v))
    else:
        a, fa = icosphere(2)
        v = np.vstack([a, 0.3 * a])
        mesh = polygon_mesh(np.vstack([fa, fa + len(a)]), len(v))
    springs = TargetSprings(mesh, v, bending=True, internal=True)
    order = np.random.default_rng(3).permutation(len(v))
    first = springs.struts_from(order[: len(v) // 3])
    again = springs.struts_from(order)
    expected = internal_pairs(mesh, v)
    assert len(expected) >= 0.5 * len(v)

    def rows(pairs):
        return pairs[np.lexsort(pairs.T[::-1])]

    np.testing.assert_array_equal(rows(again), rows(expected))
    chosen = np.isin(expected[:, 0], order[: len(v) // 3])
    np.testing.assert_array_equal(rows(first), rows(expected[chosen]))


@pytest.mark.parametrize("shape", ["tube of quads and fans", "cylinder with 40-gon caps",
                                   "sphere", "three faces on one edge"])  # fmt: skip
def test_a_first_solves_own_surface_springs_are_those_gathered_from_the_whole_mesh(shape):
    # A pair's first solve builds only its region's surface springs; every later one gathers
    # them from the whole mesh's. Both must be the same springs in the same order.
    if shape == "tube of quads and fans":
        v, faces = tube(12, 9)
    elif shape == "cylinder with 40-gon caps":
        v, faces = ngon_cylinder(40)
    elif shape == "sphere":
        v, faces = icosphere(2)
    else:
        v = np.random.default_rng(0).normal(size=(5, 3))
        faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    mesh = polygon_mesh(faces, len(v))
    rng = np.random.default_rng(7)
    for share in (0.05, 0.3, 1.0):
        free = rng.random(len(v)) < share
        free[rng.integers(len(v))] = True
        own = TargetSprings(mesh, v, bending=True, internal=False).around(free)
        later = TargetSprings(mesh, v, bending=True, internal=False)
        later.whole_surface_wanted = True
        gathered = later.around(free)
        np.testing.assert_array_equal(own.pairs, gathered.pairs)
        np.testing.assert_array_equal(own.kinds, gathered.kinds)
        assert len(own) > 0


@pytest.mark.parametrize("shape", ["cylinder with 40-gon caps", "nested spheres"])
def test_a_patch_takes_from_its_regions_springs_those_it_would_gather(shape):
    # The inversion repair solves a patch inside the solve's region and takes its springs from
    # the region's: the same springs, kinds and order as gathering them for the patch, struts
    # kept only from the vertex they were cast from.
    if shape == "cylinder with 40-gon caps":
        v, faces = ngon_cylinder(40)
    else:
        a, fa = icosphere(2)
        v, faces = np.vstack([a, 0.3 * a]), np.vstack([fa, fa + len(a)])
    mesh = polygon_mesh(faces, len(v))
    rng = np.random.default_rng(5)
    springs = TargetSprings(mesh, v, bending=True, internal=True)
    checked_struts = 0
    for share in (0.2, 0.6):
        region = rng.random(len(v)) < share
        network = springs.around(region)
        patch = region & (rng.random(len(v)) < 0.5)
        taken = network.subset(springs.felt_by(network, patch))
        gathered = springs.around(patch)
        np.testing.assert_array_equal(taken.pairs, gathered.pairs)
        np.testing.assert_array_equal(taken.kinds, gathered.kinds)
        # Struts with an end in the patch cast from outside it are the ones to drop.
        struts = network.pairs[network.kinds == INTERNAL]
        checked_struts += np.count_nonzero(patch[struts].sum(axis=1) == 1)
    assert checked_struts > 0


def test_the_preconditioners_laplacian_sums_springs_gradient_term_and_shift_in_one_pass():
    # Built from the springs' and the quadratic's entries at once; it must be the sum of the
    # matrices the energy uses: D^T diag(w) D + q Q, plus the shift times its diagonal's mean.
    v, faces = tube(10, 8)
    mesh = polygon_mesh(faces, len(v))
    network = build_springs(mesh, v, bending=True, internal=False)
    rng = np.random.default_rng(2)
    free = rng.random(len(v)) < 0.6
    blocks = rng.normal(size=(len(mesh.triangles), 3, 3))
    quadratic = TriangleBlocks(blocks + blocks.transpose(0, 2, 1), mesh.triangles)
    layout = FreeLayout(network.pairs, free, v, quadratic)
    weights = rng.random(len(layout.spring_index)) * (rng.random(len(layout.spring_index)) > 0.2)
    d = layout.incidence.toarray()
    springs_part = d.T @ np.diag(weights) @ d
    expected = springs_part + 0.7 * layout.quad.toarray()
    expected += 1e-3 * np.diag(expected).mean() * np.eye(layout.n_free)
    got = layout.laplacian(weights, 0.7, diagonal_shift=1e-3).toarray()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(layout.laplacian(weights).toarray(), springs_part, atol=1e-12)


def test_struts_spread_from_a_coarse_cast_match_exact_casting():
    positions, faces = tube(60, 40)
    mesh = polygon_mesh(faces, len(positions))
    exact = internal_pairs(mesh, positions)
    level = next(
        lv for lv in build_hierarchy(positions, mesh.triangles, 300) if len(lv.vertices) < 800
    )
    spread = internal_pairs(mesh, positions, cast_on=(level.vertices, level.triangles))
    assert len(spread) >= 0.9 * len(exact)
    length = lambda p: np.linalg.norm(positions[p[:, 0]] - positions[p[:, 1]], axis=1)  # noqa: E731
    assert np.median(length(spread)) == pytest.approx(np.median(length(exact)), rel=0.05)


def test_polygons_object_and_array_faces_agree():
    positions, faces = tube(5, 6)
    mesh_a = polygon_mesh(faces, len(positions))
    quads = faces.indices[: 4 * 4 * 6].reshape(-1, 4)
    tris = faces.indices[4 * 4 * 6 :].reshape(-1, 3)
    mesh_b = polygon_mesh([*quads.tolist(), *tris.tolist()], len(positions))
    assert np.array_equal(mesh_a.edges, mesh_b.edges)
    assert isinstance(faces, Polygons)


def brute_force_first_hits(positions, triangles, origins, directions, limit, own):
    """The nearest crossing of each ray with any triangle, every pair tested (Moller-Trumbore)."""
    c = positions[triangles]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    d = directions[:, None, :]
    p = np.cross(d, e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = origins[:, None, :] - c[None, :, 0]
        u = np.einsum("rtk,rtk->rt", s, p) / det
        q = np.cross(s, e1[None])
        v = np.einsum("rtk,rtk->rt", d.repeat(len(triangles), 1), q) / det
        t = np.einsum("tk,rtk->rt", e2, q) / det
    hit = (np.abs(det) > 1e-30) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= limit)
    hit &= ~np.any(triangles[None, :, :] == own[:, None, None], axis=2)
    t = np.where(hit, t, np.inf)
    nearest = np.argmin(t, axis=1)  # the lowest index among equally near ones
    found = np.isfinite(t[np.arange(len(t)), nearest])
    return np.where(found, nearest, -1), np.where(found, t[np.arange(len(t)), nearest], np.inf)


def tube_around_a_fine_sphere():
    """Triangles of two sizes: a coarse tube, a finely divided small ball inside it."""
    positions, faces = tube(12, 10)
    outer = polygon_mesh(faces, len(positions)).triangles
    ball, inner = icosphere(3, radius=0.05)
    ball = ball + [0.0, 0.0, 2.0]
    return np.vstack([positions, ball]), np.vstack([outer, inner + len(positions)])


@pytest.mark.parametrize(
    "structure",
    [ray_casting.TriangleGrid, ray_casting.TriangleTree, ray_casting.triangle_index],
    ids=["grid", "tree", "chosen"],
)
@pytest.mark.parametrize(
    "shape", ["cylinder with 96-gon caps", "icosphere", "tube", "tube around a fine sphere"]
)
@pytest.mark.parametrize("limit", [3.0, np.inf], ids=["within 3", "unlimited"])
def test_ray_casting_finds_the_nearest_crossing_of_every_ray(shape, structure, limit):
    rng = np.random.default_rng(7)
    if shape == "icosphere":
        positions, triangles = icosphere(2)
    elif shape == "tube":
        positions, faces = tube(12, 10)
        triangles = polygon_mesh(faces, len(positions)).triangles
    elif shape == "tube around a fine sphere":
        positions, triangles = tube_around_a_fine_sphere()
    else:
        positions, faces = ngon_cylinder(96)
        triangles = polygon_mesh(faces, len(positions)).triangles
    # From every vertex: about inwards, and any way (grazing rays and misses too). Random
    # directions never pass exactly through an edge, where rounding could decide either way.
    origins = np.vstack([positions, positions])
    inward = positions.mean(axis=0) - positions
    directions = np.vstack(
        [inward + 0.3 * rng.normal(size=positions.shape), rng.normal(size=positions.shape)]
    )
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    own = np.tile(np.arange(len(positions)), 2)
    index = structure(positions, triangles)
    hits = ray_casting.first_hits(index, origins, directions, limit, ignore_vertex=own)
    expected, distance = brute_force_first_hits(
        positions, triangles, origins, directions, limit, own
    )
    assert (expected >= 0).sum() > 0.5 * len(origins)
    np.testing.assert_array_equal(hits.triangle, expected)
    np.testing.assert_allclose(hits.distance, distance, rtol=1e-12)


@pytest.mark.parametrize(
    "structure",
    [ray_casting.TriangleGrid, ray_casting.TriangleTree, ray_casting.triangle_index],
    ids=["grid", "tree", "chosen"],
)
def test_rays_cast_against_no_triangles_hit_nothing(structure):
    positions, _ = icosphere(1)
    index = structure(positions, np.zeros((0, 3), dtype=np.int64))
    directions = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    hits = ray_casting.first_hits(index, positions, directions, 3.0)
    assert (hits.triangle == -1).all() and np.isinf(hits.distance).all()


def test_a_cylinder_with_ngon_caps_gets_a_strut_through_its_volume_from_every_vertex():
    # Blender's own cylinder: no vertex inside the caps, every strut ends on the far wall.
    positions, faces = ngon_cylinder(256, radius=1.0, depth=2.0)
    mesh = polygon_mesh(faces, len(positions))
    struts = internal_pairs(mesh, positions)
    has_strut = np.zeros(len(positions), dtype=bool)
    has_strut[struts.ravel()] = True
    assert has_strut.all()
    length = np.linalg.norm(positions[struts[:, 0]] - positions[struts[:, 1]], axis=1)
    assert length.min() >= 2.0 - 1e-9  # across the whole diameter or the whole height


def test_casting_against_an_ngon_tests_a_few_triangles_per_ray_whatever_its_size(monkeypatch):
    # A fan of an n-gon's triangles all reach across it: a ray meeting it had to be tested
    # against some n / 2 of them, so casting grew with the square of the vertex count.
    tested = []
    crossing = ray_casting._crossing

    def counting(origin, *rest):
        tested.append(len(origin))
        return crossing(origin, *rest)

    monkeypatch.setattr(ray_casting, "_crossing", counting)
    per_ray = {}
    for segments in (64, 1024):
        tested.clear()
        positions, faces = ngon_cylinder(segments)
        internal_pairs(polygon_mesh(faces, len(positions)), positions)
        per_ray[segments] = sum(tested) / len(positions)
    assert per_ray[1024] < 2.0 * per_ray[64], per_ray
