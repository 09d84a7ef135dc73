# SPDX-License-Identifier: GPL-3.0-or-later
"""A target of its own topology: the transfer through a correspondence found from geometry."""

import numpy as np
import pytest
from procedural_meshes import bend, bump, tube

from solver import Polygons, Transfer, transfer
from solver.surface_correspondence import closest_on_triangles, surface_bend


def relative_error(result, reference, rest) -> float:
    return float(
        np.sqrt(np.mean(np.sum((result - reference) ** 2, axis=1)))
        / np.sqrt(np.mean(np.sum((reference - rest) ** 2, axis=1)))
    )


def thicker(z, angle):
    """A target of another build: broader, and flattened across."""
    return 0.6 + 0.05 * np.sin(z), 0.5 + 0.0 * angle


def test_a_target_of_another_topology_bends_as_the_source_does():
    source, faces = tube(40, 24)
    target, target_faces = tube(31, 17, profile=thicker)  # other vertices and faces
    deformed = bend(source, np.radians(70), 1.5, 2.5)
    t = Transfer(source, target, faces, target_faces=target_faces)
    result = t.solve(deformed).positions
    assert result.shape == target.shape
    reference = bend(target, np.radians(70), 1.5, 2.5)
    assert relative_error(result, reference, target) < 0.05
    # What the source does not move stays where the target has it.
    still = target[:, 2] < 1.2
    assert np.abs(result[still] - target[still]).max() < 1e-9
    assert t.correspondence.folded_share < 0.01
    assert np.median(t.correspondence.distance) < 0.01
    quality = t.solve(deformed).info.correspondence  # what a report holds
    assert quality["median_distance"] == np.median(t.correspondence.distance)
    assert quality["largest_distance"] == t.correspondence.distance.max()
    assert quality["folded_share"] == t.correspondence.folded_share
    assert transfer_info_of_same_topology(source, faces).correspondence == {}


def test_a_target_crowding_its_vertices_at_one_end_is_bound_where_it_lies():
    """A decimated mesh keeps its vertices where the detail is (a body's face and hands): the
    vertices' centroid and spread then lie off the surface's, and a fit from them slides
    along the part. Here the target is the source's own surface, its rings crowded at the
    top: every target vertex belongs where it is."""
    source, faces = tube(40, 24)
    target, target_faces = tube(31, 17)
    target[:, 2] = 4.0 * (target[:, 2] / 4.0) ** 0.5
    t = Transfer(source, target, faces, target_faces=target_faces)
    gap = np.linalg.norm(t.correspondence.binding.read(source) - target, axis=1)
    assert np.median(gap) < 0.01 and gap.max() < 0.1  # the tube is 4 long, 1 across


def test_a_coarse_target_without_landmarks_says_they_would_hold_its_features():
    # A coarse target's face features are a few vertices, which a binding from geometry alone
    # misses by millimetres; landmarks fix most of it, and the result says so.
    source, faces = tube(40, 24)
    deformed = bend(source, np.radians(40), 1.5, 2.5)

    def says_landmarks(target, target_faces, **marks):
        t = Transfer(source, target, faces, target_faces=target_faces, **marks)
        return any("landmarks on the lids" in w for w in t.solve(deformed).info.warnings)

    coarse, coarse_faces = tube(9, 8)  # 74 vertices to the source's 962
    assert says_landmarks(coarse, coarse_faces)
    # The first and last vertices of both tubes: one end's ring start, the other's.
    ends = [(np.array([0]), np.array([0])), (np.array([961]), np.array([73]))]
    assert not says_landmarks(coarse, coarse_faces, landmarks=ends)
    assert not says_landmarks(*tube(31, 17))  # 529 vertices: not coarse


def transfer_info_of_same_topology(source, faces):
    return Transfer(source, source * 1.1, faces).solve(source).info


def test_a_target_with_a_loose_vertex_is_bound_and_bent_too():
    source, faces = tube(40, 24)
    target, target_faces = tube(31, 17, profile=thicker)
    target = np.vstack([target, [[0.3, 0.2, 2.0]]])  # on no face, inside the tube
    deformed = bend(source, np.radians(70), 1.5, 2.5)
    t = Transfer(source, target, faces, target_faces=target_faces)
    result = t.solve(deformed).positions
    assert result.shape == target.shape and np.isfinite(result).all()
    reference = bend(target, np.radians(70), 1.5, 2.5)
    assert relative_error(result[:-1], reference[:-1], target[:-1]) < 0.05


def test_faces_equal_to_the_sources_take_the_same_topology_path_bitwise():
    source, faces = tube(20, 12)
    target, _ = tube(20, 12, profile=thicker)
    deformed = bend(source, np.radians(50), 1.5, 2.5)
    alone = transfer(source, deformed, target, faces)
    given = transfer(source, deformed, target, faces, target_faces=faces)
    assert np.array_equal(alone, given)
    assert Transfer(source, target, faces, target_faces=faces).correspondence is None


def test_a_target_the_source_does_not_cover_is_refused():
    source, faces = tube(20, 12)
    one, one_faces = tube(20, 12, length=4.0)
    # Two tubes side by side: the source can lie over one of them only.
    other = one + [3.0, 0.0, 0.0]
    target = np.vstack([one, other])
    sizes = np.concatenate([one_faces.sizes, one_faces.sizes])
    indices = np.concatenate([one_faces.indices, one_faces.indices + len(one)])
    with pytest.raises(ValueError, match="does not cover the target"):
        Transfer(source, target, faces, target_faces=Polygons(sizes, indices))


def test_source_shapes_keep_the_sources_vertex_count():
    source, faces = tube(20, 12)
    target, target_faces = tube(15, 10)
    t = Transfer(source, target, faces, target_faces=target_faces)
    with pytest.raises(ValueError, match=rf"expected shape \({len(source)}, 3\)"):
        t.solve(target)


def turned_tubes():
    """A source tube and a target tube of its own mesh, turned a quarter about its axis: the
    same surface, so only landmarks can say that the target's +y side is the source's +x."""
    source, faces = tube(40, 24)
    target, target_faces = tube(31, 17)
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    target = target @ quarter.T
    marks = []
    for z in (0.5, 2.0, 3.5):
        for angle in (0.0, np.pi / 2):
            point = np.array([0.5 * np.cos(angle), 0.5 * np.sin(angle), z])
            on_source = np.argmin(np.linalg.norm(source - point, axis=1))
            on_target = np.argmin(np.linalg.norm(target - quarter @ point, axis=1))
            marks.append(([on_source], [on_target]))
    return source, faces, target, target_faces, marks


def test_landmarks_say_how_a_target_the_surfaces_cannot_tell_apart_is_turned():
    source, faces, target, target_faces, marks = turned_tubes()
    deformed = bump(source, 0.0)
    reference = bump(target, np.pi / 2)  # the bump on the side the landmarks name
    plain = transfer(source, deformed, target, faces, target_faces=target_faces)
    marked = transfer(source, deformed, target, faces, target_faces=target_faces, landmarks=marks)
    assert relative_error(plain, reference, target) > 1.0  # geometry alone: the source's side
    assert relative_error(marked, reference, target) < 0.3
    peak = target[np.argmax(np.linalg.norm(marked - target, axis=1))]
    assert peak[1] > 0.45 and abs(peak[0]) < 0.1


@pytest.mark.parametrize(
    ("landmarks", "target_faces", "message"),
    [
        ([([0], [1])], None, "need target_faces"),
        ([([0], [10_000])], True, r"landmarks\[0\]: target vertex 10000 is not among"),
        ([([0], [1]), ([], [2])], True, r"landmarks\[1\]: expected the source vertices"),
        ([(0, 1, 2)], True, r"landmarks\[0\]: expected a pair"),
        ([([0.5], [1])], True, r"landmarks\[0\]: expected the source vertices"),
    ],
)
def test_landmarks_that_are_not_index_pairs_of_the_two_meshes_are_refused(
    landmarks, target_faces, message
):
    source, faces = tube(20, 12)
    target, own_faces = tube(15, 10)
    with pytest.raises(ValueError, match=message):
        Transfer(
            source,
            target if target_faces else source,
            faces,
            target_faces=own_faces if target_faces else None,
            landmarks=landmarks,
        )


def test_a_kept_correspondence_gives_the_same_answers_without_finding_it_again():
    source, faces = tube(40, 24)
    target, target_faces = tube(31, 17, profile=thicker)
    deformed = bend(source, np.radians(70), 1.5, 2.5)
    found = Transfer(source, target, faces, target_faces=target_faces)
    kept = Transfer(
        source, target, faces, target_faces=target_faces, correspondence=found.correspondence
    )
    assert kept.correspondence is found.correspondence
    assert kept.setup_seconds < found.correspondence.seconds  # not searched again
    assert np.array_equal(kept.solve(deformed).positions, found.solve(deformed).positions)
    other, other_faces = tube(15, 10)
    with pytest.raises(ValueError, match=r"correspondence.binding.corners: expected shape"):
        Transfer(
            source, other, faces, target_faces=other_faces, correspondence=found.correspondence
        )
    with pytest.raises(ValueError, match="needs target_faces"):
        Transfer(source, source, faces, correspondence=found.correspondence)


def test_the_closest_point_of_a_triangle_is_in_each_of_its_regions():
    corners = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]] * 5)
    points = np.array([
        [0.2, 0.2, 1.0],  # over the face
        [-1.0, -1.0, 0.0],  # beyond corner a
        [2.0, -0.5, 0.0],  # beyond corner b
        [0.5, -1.0, 0.3],  # beyond edge ab
        [1.0, 1.0, 0.0],  # beyond edge bc
    ])  # fmt: skip
    closest, weights = closest_on_triangles(points, corners)
    want = np.array([[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0]])
    assert np.allclose(closest, want)
    assert np.allclose(weights.sum(axis=1), 1.0) and (weights >= 0).all()


def icosphere(levels: int, radius: float = 1.0):
    """A sphere of triangles: an icosahedron split ``levels`` times."""
    t = (1.0 + 5**0.5) / 2.0
    vertices = [
        (-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
        (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1),
    ]  # fmt: skip
    faces = [
        (0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
        (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
        (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1),
    ]  # fmt: skip
    vertices = [np.array(v, float) / np.linalg.norm(v) for v in vertices]

    def half(a, b, middle):
        key = (min(a, b), max(a, b))
        if key not in middle:
            point = vertices[a] + vertices[b]
            vertices.append(point / np.linalg.norm(point))
            middle[key] = len(vertices) - 1
        return middle[key]

    for _ in range(levels):
        middle: dict = {}
        split = []
        for a, b, c in faces:
            ab, bc, ca = half(a, b, middle), half(b, c, middle), half(c, a, middle)
            split += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = split
    return radius * np.array(vertices), np.array(faces)


def test_a_sphere_bends_alike_at_two_resolutions_and_a_plane_not_at_all():
    coarse, coarse_faces = icosphere(2, radius=2.0)
    fine, fine_faces = icosphere(4, radius=2.0)
    a = surface_bend(coarse, coarse_faces)
    b = surface_bend(fine, fine_faces)
    assert len(fine) > 10 * len(coarse)
    assert np.median(a) == pytest.approx(np.median(b), rel=0.15)  # a curvature, not per edge
    assert np.median(b) < 0  # the neighbours lie inside the outward normal
    x, y = np.meshgrid(np.arange(6.0), np.arange(5.0) * 1.3, indexing="ij")
    plane = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    a_, b_ = np.meshgrid(np.arange(5), np.arange(4), indexing="ij")
    corner = (a_ * 5 + b_).ravel()
    plane_faces = np.concatenate(
        [
            np.stack([corner, corner + 5, corner + 6], 1),
            np.stack([corner, corner + 6, corner + 1], 1),
        ]
    )
    assert np.abs(surface_bend(plane, plane_faces)).max() < 1e-12
