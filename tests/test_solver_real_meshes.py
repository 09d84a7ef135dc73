# SPDX-License-Identifier: GPL-3.0-or-later
"""The shared real meshes: the ICT face (open boundaries, 56 parts, quads) and MakeHuman bodies.

Skipped with a reason when ../shared/data is absent.
"""

import numpy as np
import pytest
from procedural_meshes import TransferCase

from solver import Polygons, Transfer

# Real meshes from ../shared/data (skipped without them), each a second or more.
pytestmark = pytest.mark.slow


def edge_errors(positions, reference, edge):
    e = np.linalg.norm(positions - reference, axis=1) / edge
    return float(e.mean()), float(e.max())


@pytest.fixture(scope="module")
def ict_transfer(ict_face):
    d = ict_face
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    return d, Transfer(d["neutral"], d["subjects"][0], faces)


@pytest.mark.parametrize("expression", ["jawOpen", "mouthSmile_L", "eyeBlink_L", "mouthPucker"])
def test_ict_face_expressions_converge_close_to_the_linear_model(ict_transfer, expression):
    d, t = ict_transfer
    j = list(d["expr_names"]).index(expression)
    r = t.solve(d["expr_meshes_on_neutral"][j])
    assert r.info.parts == 56
    assert r.info.converged, r.info.warnings
    assert np.all(np.isfinite(r.positions))
    # The face model is linear: the offset copy is its exact answer, so it is a yardstick.
    mean, worst = edge_errors(r.positions, d["gt_subject_expr"][0, j], t.edge_scale)
    assert mean < 0.15 and worst < 2.5
    unmoved = np.all(d["expr_deltas"][j] == 0, axis=1)
    assert np.array_equal(r.positions[unmoved], d["subjects"][0][unmoved])


def test_ict_face_parts_that_move_rigidly_follow_the_source(ict_transfer):
    d, t = ict_transfer
    j = list(d["expr_names"]).index("jawOpen")
    r = t.solve(d["expr_meshes_on_neutral"][j])
    gt = d["gt_subject_expr"][0, j]
    delta = d["expr_deltas"][j]
    part = t.setup.part
    moved_parts = [
        p for p in range(t.setup.n_parts) if np.all(np.any(delta[part == p] != 0, axis=1))
    ]
    assert moved_parts, "jawOpen moves the lower teeth and gums as whole parts"
    for p in moved_parts:
        idx = part == p
        assert np.abs(r.positions[idx] - gt[idx]).max() < 0.5 * t.edge_scale


@pytest.fixture(scope="module")
def makehuman_transfers(makehuman):
    d = makehuman
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    return d, {k: Transfer(d["rest"][0], d["rest"][k], faces) for k in (1, 2)}


@pytest.mark.parametrize("target", [1, 2])
@pytest.mark.parametrize("pose", [0, 1])
def test_makehuman_poses_converge_and_beat_the_offset_copy(makehuman_transfers, target, pose):
    d, transfers = makehuman_transfers
    t = transfers[target]
    source_deformed = d["posed"][0, pose]
    reference = d["posed"][target, pose]
    r = t.solve(source_deformed)
    assert r.info.converged, r.info.warnings
    assert np.all(np.isfinite(r.positions))
    offset = t.solve(source_deformed, method="offset").positions
    ours, _ = edge_errors(r.positions, reference, t.edge_scale)
    theirs, _ = edge_errors(offset, reference, t.edge_scale)
    assert ours < 0.5 * theirs
    assert r.info.inverted_triangles <= r.info.inverted_in_guess


@pytest.mark.parametrize("unit", [0, 1, 2, 3])
def test_makehuman_expressions_converge_without_nan(makehuman_transfers, unit):
    d, transfers = makehuman_transfers
    t = transfers[1]
    r = t.solve(d["expr"][0, unit])
    assert r.info.converged, r.info.warnings
    assert np.all(np.isfinite(r.positions))
    mean, _ = edge_errors(r.positions, d["expr"][1, unit], t.edge_scale)
    assert mean < 0.1


def relative_error(positions, reference, target_rest, expression):
    """``rel`` of the brief: RMS |Y - GT| / RMS |GT - T|, after a rigid fit for poses."""
    if not expression:
        from solver.rigid_alignment import fit_rigid

        positions = fit_rigid(positions, reference).apply(positions)
    motion = np.sqrt(np.mean(np.sum((reference - target_rest) ** 2, axis=1)))
    return float(np.sqrt(np.mean(np.sum((positions - reference) ** 2, axis=1))) / motion)


@pytest.mark.parametrize("target", [1, 2])
@pytest.mark.parametrize("unit", [0, 1, 2, 3])
def test_the_equilibrium_is_never_behind_the_gradient_transfer_it_starts_from(
    makehuman_transfers, target, unit
):
    """Every expression unit (the artists' sculpts are the references): the stretch solve is
    at least as close as its own start, the deformation-gradient transfer in the target's
    frames with the still vertices held; where the gradients fold an eyelid it is far ahead."""
    d, transfers = makehuman_transfers
    t = transfers[target]
    source, reference = d["expr"][0, unit], d["expr"][target, unit]
    ours = t.solve(source).positions
    start = t.solve(source, method="local_deformation_gradient").positions
    rest = d["rest"][target]
    rel = relative_error(ours, reference, rest, True)
    rel_start = relative_error(start, reference, rest, True)
    assert rel <= rel_start
    if d["unit_names"][unit] == "eye-left-closure":
        assert rel <= 0.6 * rel_start


@pytest.mark.parametrize("target", [1, 2])
@pytest.mark.parametrize("pose", [0, 1])
def test_on_poses_the_equilibrium_is_not_behind_its_start_either(makehuman_transfers, target, pose):
    d, transfers = makehuman_transfers
    t = transfers[target]
    source, reference, rest = d["posed"][0, pose], d["posed"][target, pose], d["rest"][target]
    ours = relative_error(t.solve(source).positions, reference, rest, False)
    start = t.solve(source, method="local_deformation_gradient").positions
    assert ours <= relative_error(start, reference, rest, False) + 1e-6


def test_a_repeat_of_a_shape_is_solved_afresh_to_the_same_bits(makehuman_transfers):
    # The mouth unit flips lip-corner slivers and is repaired; nothing of that is remembered,
    # so a repeat runs the same stages and gives the same answer, forgotten or not.
    d, transfers = makehuman_transfers
    t = transfers[1]
    mouth = d["expr"][0, 0]
    first = t.solve(mouth)
    repeat = t.solve(mouth)
    t.forget_shapes()
    again = t.solve(mouth)
    stages = [s.stage for s in first.info.stages]
    assert stages[0] == "solve" and stages[1:] and first.info.repaired_inversions > 0
    for other in (repeat, again):
        assert [s.stage for s in other.info.stages] == stages
        assert other.info.iterations == first.info.iterations
        np.testing.assert_array_equal(other.positions, first.positions)


def test_ict_face_multigrid_agrees_with_the_factorised_solve(ict_face):
    """Many parts and held regions: the restricted prolongation must keep full rank
    (it once made the coarsest matrix exactly singular here)."""
    d = ict_face
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    j = list(d["expr_names"]).index("noseSneer_R")
    runs = {
        mg: Transfer(d["neutral"], d["subjects"][2], faces, multigrid=mg, tolerance=1e-7).solve(
            d["expr_meshes_on_neutral"][j]
        )
        for mg in (True, False)
    }
    assert runs[True].info.multigrid_levels and not runs[False].info.multigrid_levels
    assert runs[True].info.converged and runs[False].info.converged
    edge = Transfer(d["neutral"], d["subjects"][2], faces, internal=False).edge_scale
    assert np.abs(runs[True].positions - runs[False].positions).max() < 0.01 * edge


def test_the_inversion_repair_is_kept_only_when_fewer_triangles_stay_flipped(ict_face):
    """ICT mouths onto subject A: the springs fold lip slivers; the repair is kept only with
    fewer inverted triangles than the solve it started from, else dropped, saying so; what it
    keeps never flips a triangle the gradient transfer kept upright, unless it had to."""
    d = ict_face
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    t = Transfer(d["neutral"], d["subjects"][0], faces)
    for name in ("mouthPucker", "jawOpen", "mouthFunnel"):
        shape = d["expr_meshes_on_neutral"][list(d["expr_names"]).index(name)]
        plain = t.solve(shape, repair_inversions=False)
        repaired = t.solve(shape)
        assert repaired.info.inverted_triangles <= plain.info.inverted_triangles, name
        if repaired.info.repaired_inversions:
            assert repaired.info.inverted_triangles < plain.info.inverted_triangles
            assert [s.stage for s in repaired.info.stages][1:2] == ["repair"]
        elif any(s.stage == "repair" for s in repaired.info.stages):
            assert "the inversion repair did not help and was discarded" in repaired.info.warnings
            np.testing.assert_array_equal(repaired.positions, plain.positions)


def crosspose_case(data, group, name) -> TransferCase:
    """One case of makehuman_crosspose_dev.npz, by name."""
    i = list(data[f"{group}_names"]).index(name)
    arrays = [data[f"{group}_{key}"][i].astype(np.float64) for key in ("S", "Sd", "T", "GT")]
    faces = Polygons(data["poly_sizes"], data["poly_indices"])
    return TransferCase(name, *arrays, faces, expression=group == "expr")


@pytest.mark.slow
def test_a_t_posed_body_bends_its_own_elbow(makehuman_crosspose):
    case = crosspose_case(
        makehuman_crosspose, "pose", "caucasian_male_muscular t_pose+left_elbow_bent"
    )
    t = Transfer(case.source_rest, case.target_rest, case.faces)
    ours = t.solve(case.source_deformed).positions
    plain = t.solve(case.source_deformed, method="deformation_gradient").positions
    assert case.relative_error(ours) < 0.06 and case.relative_error(plain) > 0.5


@pytest.mark.slow
def test_an_expression_on_a_lowered_head_leaves_the_body_exactly_still(makehuman_crosspose):
    case = crosspose_case(
        makehuman_crosspose, "expr", "caucasian_male_muscular head_down+mouth-corner-puller"
    )
    result = Transfer(case.source_rest, case.target_rest, case.faces).solve(case.source_deformed)
    assert case.relative_error(result.positions) < 0.15
    still = np.all(case.source_deformed == case.source_rest, axis=1)
    assert still.sum() > 10_000
    assert np.array_equal(result.positions[still], case.target_rest[still])


def test_a_hand_pinned_at_half_weight_moves_half_its_free_motion(makehuman_transfers):
    """MakeHuman's wave: the raised hand, every vertex at weight 0.5, moves half of what it
    moves unpinned (it used to stay where a hard pin holds it), the rest of the body as free."""
    d, transfers = makehuman_transfers
    t = transfers[1]
    rest = d["rest"][1].astype(np.float64)
    hand = rest[:, 0] < -4.0  # the character's right hand and wrist
    weights = np.where(hand, 0.5, 0.0)
    free = t.solve(d["posed"][0, 1]).positions
    held = t.solve(d["posed"][0, 1], pinned=weights).positions
    motion = np.linalg.norm(free[hand] - rest[hand], axis=1)
    assert motion.mean() > 5.0  # the hand is raised: decimetres
    moved = np.linalg.norm(held[hand] - rest[hand], axis=1)
    np.testing.assert_allclose(moved, 0.5 * motion, rtol=1e-9)
    np.testing.assert_array_equal(held[~hand], free[~hand])
