# SPDX-License-Identifier: GPL-3.0-or-later
"""Targets in another rest pose: the deformation lands in the target's own frames.

A stretch ratio does not depend on coordinates; what the solve borrows from the source besides
the ratios (its starting guess, the regulariser, the offset guide) must not either, or a limb
that bends on the source bends about the source's axes on a target whose limb points
elsewhere. The procedural cases pose the target first and deform it in the limb's own frame
for the reference (bench/procedural_meshes.py).
"""

import numpy as np
import pytest
from procedural_meshes import (
    bent_tube_case,
    cross_pose_head_case,
    cross_pose_limb_case,
    cross_pose_parent_case,
)

from solver import Transfer


@pytest.fixture(scope="module")
def limb():
    return cross_pose_limb_case(3000)


@pytest.fixture(scope="module")
def parent():
    return cross_pose_parent_case(3000)


@pytest.fixture(scope="module")
def head():
    return cross_pose_head_case(3000)


def test_an_elbow_bends_about_the_targets_own_elbow(limb):
    local = Transfer(limb.source_rest, limb.target_rest, limb.faces).solve(limb.source_deformed)
    world = Transfer(limb.source_rest, limb.target_rest, limb.faces, frames="world").solve(
        limb.source_deformed
    )
    assert limb.relative_error(local.positions) < 0.02
    assert limb.relative_error(local.positions) < 0.2 * limb.relative_error(world.positions)
    assert local.info.frames == "local" and world.info.frames == "world"
    # The target's arm points 60 degrees away (a part of that absorbed by the global fit).
    assert 30.0 < local.info.largest_turn_degrees <= 60.0
    assert local.info.turned_triangles > 0 and world.info.turned_triangles == 0


def test_an_expression_lands_on_the_lowered_head(head):
    t = Transfer(head.source_rest, head.target_rest, head.faces)
    local = t.solve(head.source_deformed)
    world = Transfer(head.source_rest, head.target_rest, head.faces, frames="world").solve(
        head.source_deformed
    )
    assert head.relative_error(local.positions) < 0.02
    assert head.relative_error(local.positions) < 0.1 * head.relative_error(world.positions)


def test_a_waist_bent_below_a_turned_arm_carries_the_arm_as_it_stands(parent):
    """The source bends a joint above the target's turned one: the turned part rides along
    in its own pose, so its turn must not be applied to the waist's bend."""
    t = Transfer(parent.source_rest, parent.target_rest, parent.faces)
    local = t.solve(parent.source_deformed)
    world = Transfer(parent.source_rest, parent.target_rest, parent.faces, frames="world").solve(
        parent.source_deformed
    )
    assert local.info.turned_triangles > 0
    assert parent.relative_error(local.positions) < 0.02
    assert parent.relative_error(local.positions) < 0.25 * parent.relative_error(world.positions)


def test_a_joint_below_the_targets_turn_is_turned_by_its_own_frame(limb):
    """Where the source bends at or below the target's turned joint, chaining the rotations
    gives each gradient's own turn, R Q R^T."""
    setup = Transfer(limb.source_rest, limb.target_rest, limb.faces).setup
    source = setup.measure_source(limb.source_deformed)
    chained = setup.chained_turns.turn_gradients(source.gradients, source.static)
    own = setup.frames.turn_gradients(source.gradients)
    assert np.abs(chained - own).max() < 0.02 * np.abs(own).max()


@pytest.mark.parametrize("case_name", ["limb", "head", "parent"])
def test_what_the_source_does_not_move_stays_exactly_still(case_name, request):
    case = request.getfixturevalue(case_name)
    static = np.all(case.source_deformed == case.source_rest, axis=1)
    assert 0.2 * len(static) < static.sum() < len(static)
    t = Transfer(case.source_rest, case.target_rest, case.faces)
    for method in ("stretch", "local_deformation_gradient"):
        result = t.solve(case.source_deformed, method=method).positions
        assert np.array_equal(result[static], case.target_rest[static])


def test_ratio_zero_and_the_unmoved_source_give_the_target_exactly(limb):
    t = Transfer(limb.source_rest, limb.target_rest, limb.faces)
    assert np.array_equal(t.solve(limb.source_deformed, ratio=0.0).positions, limb.target_rest)
    assert np.array_equal(t.solve(limb.source_rest).positions, limb.target_rest)


def test_half_the_ratio_bends_half_way_about_the_targets_axis(limb):
    """Interpolation in the target's frames: half the elbow's angle, in the arm's plane."""
    t = Transfer(limb.source_rest, limb.target_rest, limb.faces)
    half = t.solve(limb.source_deformed, ratio=0.5).positions
    full = t.solve(limb.source_deformed).positions
    tip = np.argmax(limb.source_rest[:, 2])
    rest_tip = limb.target_rest[tip]
    # The elbow sits on the posed arm; the tip swings about it by half the full swing.
    assert np.linalg.norm(half[tip] - rest_tip) == pytest.approx(
        np.linalg.norm(full[tip] - rest_tip) * np.sin(np.radians(17.5)) / np.sin(np.radians(35)),
        rel=0.1,
    )


def test_the_plain_deformation_gradient_stays_in_world_axes(limb):
    """Sumner and Popovic's method is the field's reference: it is not turned."""
    t = Transfer(limb.source_rest, limb.target_rest, limb.faces)
    plain = t.solve(limb.source_deformed, method="deformation_gradient").positions
    world = Transfer(limb.source_rest, limb.target_rest, limb.faces, frames="world")
    assert np.array_equal(
        plain, world.solve(limb.source_deformed, method="deformation_gradient").positions
    )
    local = t.solve(limb.source_deformed, method="local_deformation_gradient").positions
    assert limb.relative_error(local) < 0.02 < 0.05 < limb.relative_error(plain)


def test_a_target_in_the_sources_pose_gets_the_world_axis_transfer_to_the_bit():
    """Where no part of the target is turned beyond the dead zone, nothing is turned."""
    case = bent_tube_case(2000)
    local = Transfer(case.source_rest, case.target_rest, case.faces)
    result = local.solve(case.source_deformed)
    assert result.info.turned_triangles == 0
    world = Transfer(case.source_rest, case.target_rest, case.faces, frames="world")
    assert np.array_equal(result.positions, world.solve(case.source_deformed).positions)


def test_a_pairs_dead_zone_starts_above_the_turn_most_of_its_surface_shows():
    """Two builds standing alike differ by the turn their surface shows at the median (by
    area): the dead zone starts a little above it, within its floor and its cap."""
    from solver.local_frames import (
        BUILD_TURN_SHARE,
        DEAD_ZONE_DEGREES,
        DEAD_ZONE_FLOOR_DEGREES,
        pair_dead_zone,
    )

    def about_z(degrees):
        a = np.radians(np.asarray(degrees, dtype=float))
        r = np.zeros((len(a), 3, 3))
        r[:, 0, 0] = r[:, 1, 1] = np.cos(a)
        r[:, 0, 1], r[:, 1, 0], r[:, 2, 2] = -np.sin(a), np.sin(a), 1.0
        return r

    width = DEAD_ZONE_DEGREES[1] - DEAD_ZONE_DEGREES[0]
    arms = [12.0] * 10
    alike = pair_dead_zone(about_z([0.3] * 90 + arms), np.ones(100), DEAD_ZONE_DEGREES)
    assert alike == pytest.approx((DEAD_ZONE_FLOOR_DEGREES, DEAD_ZONE_FLOOR_DEGREES + width))
    apart = pair_dead_zone(about_z([5.0] * 90 + arms), np.ones(100), DEAD_ZONE_DEGREES)
    assert apart[0] == pytest.approx(BUILD_TURN_SHARE * 5.0) and apart[0] < 12.0
    turned = pair_dead_zone(about_z([30.0] * 80 + [0.0] * 20), np.ones(100), DEAD_ZONE_DEGREES)
    assert turned == pytest.approx(DEAD_ZONE_DEGREES)
    # By area, not by vertex: a few heavy vertices turned 6 degrees are most of the surface.
    mass = np.r_[np.ones(90), np.full(10, 20.0)]
    heavy = pair_dead_zone(about_z([0.0] * 90 + [6.0] * 10), mass, DEAD_ZONE_DEGREES)
    assert heavy[0] == pytest.approx(BUILD_TURN_SHARE * 6.0)


def test_a_turned_target_is_still_an_exact_similarity():
    """A target that is the source turned, moved and scaled gets the deformation turned."""
    case = cross_pose_limb_case(2000)
    angle = np.radians(50.0)
    turn = np.array(
        [[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]]
    )
    target = 1.3 * case.source_rest @ turn.T + [1.0, -2.0, 0.5]
    result = Transfer(case.source_rest, target, case.faces).solve(case.source_deformed)
    expected = 1.3 * case.source_deformed @ turn.T + [1.0, -2.0, 0.5]
    assert result.info.turned_triangles == 0
    scale = np.linalg.norm(expected - target, axis=1).max()
    assert np.abs(result.positions - expected).max() < 1e-3 * scale


@pytest.mark.parametrize("pose_degrees", [0.5, 12.0, 16.0, 30.0])
def test_the_coarse_probe_gives_the_field_the_fine_solve_gives(pose_degrees, monkeypatch):
    """On a mesh with a hierarchy, a coarse probe skips the fine field for a target turned
    nowhere: the field it gives is the fine one, on either side of the dead zone."""
    from solver import local_frames

    case = cross_pose_limb_case(9000, pose_degrees=pose_degrees)
    probed = Transfer(case.source_rest, case.target_rest, case.faces).setup
    assert probed.hierarchy, "the case must be large enough for the probe to run"
    monkeypatch.setattr(local_frames, "PROBE_MARGIN_DEGREES", 1e9)  # the probe never skips
    fine = Transfer(case.source_rest, case.target_rest, case.faces).setup.frames
    for name in ("vertex", "triangle", "vertex_turned", "triangle_turned", "vertex_degrees"):
        assert np.array_equal(getattr(probed.frames, name), getattr(fine, name)), name
    assert fine.any_turned == (pose_degrees > 20.0)


def stretch_starts_one_by_one(parent, distance, ramp, reach):
    """Where each vertex's stretch begins, walking the tree a vertex at a time from its roots
    (the rule of solver.chained_frames written out plainly)."""
    n = len(parent)
    children = [[] for _ in range(n)]
    for v in range(n):
        if parent[v] != v:
            children[parent[v]].append(v)
    start = np.arange(n)
    ramp_start = np.arange(n)
    queue = [v for v in range(n) if parent[v] == v]
    while queue:
        a = queue.pop()
        for v in children[a]:
            if ramp[a]:
                ramp_start[v] = start[v] = ramp_start[a]
            else:
                short = distance[a] - distance[start[a]] < reach
                ramp_start[v] = start[a] if short else a
                start[v] = ramp_start[v] if ramp[v] else start[a]
            queue.append(v)
    return start


def test_the_stretch_starts_follow_the_rule_vertex_by_vertex(parent):
    from scipy.sparse.csgraph import dijkstra

    from solver.chained_frames import JOINT_REACH

    t = Transfer(parent.source_rest, parent.target_rest, parent.faces)
    chain = t.setup.chained_turns
    static = np.linalg.norm(parent.source_deformed - parent.source_rest, axis=1) < 1e-9
    roots = np.flatnonzero(static)
    distance, predecessor = dijkstra(
        chain.graph, indices=roots, min_only=True, return_predecessors=True
    )[:2]
    tree = np.where(predecessor < 0, np.arange(chain.n), predecessor)
    reach = JOINT_REACH * chain.frames.length
    rng = np.random.default_rng(3)
    # The target's own ramps, then ramps scattered at random: stretches nested many deep.
    for ramp in (chain.ramp.copy(), rng.random(chain.n) < 0.3):
        chain.ramp = ramp
        expected = stretch_starts_one_by_one(tree, distance, ramp, reach)
        assert (expected != np.arange(chain.n)).any()
        np.testing.assert_array_equal(chain._stretch_starts(tree, distance), expected)


def test_a_mirror_image_target_gets_the_mirror_image_of_the_transfer(limb):
    """A target that is the source's mirror image (a negative-scale object) is inside out
    under the shared faces: its springs would fold every triangle back. It is solved through
    its reflection, so the answer is the mirrored transfer, to the bit, with nothing inverted."""
    mirror = np.array([-1.0, 1.0, 1.0])
    plain = Transfer(limb.source_rest, limb.target_rest, limb.faces).solve(limb.source_deformed)
    t = Transfer(limb.source_rest, limb.target_rest * mirror, limb.faces)
    mirrored = t.solve(limb.source_deformed)
    assert mirrored.info.inverted_triangles == 0
    assert mirrored.info.mirrored and not plain.info.mirrored
    np.testing.assert_array_equal(mirrored.positions, plain.positions * mirror)
    np.testing.assert_array_equal(t.target_rest, limb.target_rest * mirror)
    # A warm start from the mirrored answer starts where that answer is.
    again = t.solve(limb.source_deformed, previous=mirrored)
    assert limb.relative_error(again.positions * mirror) < 0.02


def test_a_flat_sheet_is_never_read_as_a_mirror_image():
    """Mirroring a flat sheet is the same as turning it over: no reflection is needed."""
    from solver.rigid_alignment import is_mirror_image

    rng = np.random.default_rng(3)
    sheet = np.column_stack([rng.random(200), rng.random(200), np.zeros(200)])
    assert not is_mirror_image(sheet, sheet * [1.0, 1.0, -1.0])
    blob = rng.random((200, 3))
    assert is_mirror_image(blob, blob * [1.0, -1.0, 1.0])
    assert not is_mirror_image(blob, blob @ np.diag([2.0, 1.0, 0.5]))
