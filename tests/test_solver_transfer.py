# SPDX-License-Identifier: GPL-3.0-or-later
"""What a transfer must do: identity, similarity, ratio, exact static regions, pins, options."""

import numpy as np
import pytest
from procedural_meshes import bend, bent_tube_case, tube

from solver import Transfer, transfer
from solver.local_frames import RotationField
from solver.rigid_alignment import fit_rigid
from solver.target_setup import TargetSetup


@pytest.fixture(scope="module")
def tube_case():
    return bent_tube_case(2000)


def rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def diagonal(points):
    return float(np.linalg.norm(points.max(0) - points.min(0)))


@pytest.mark.parametrize("method", ["stretch", "deformation_gradient"])
def test_target_equal_to_source_gives_the_source_deformed_back(tube_case, method):
    c = tube_case
    result = transfer(c.source_rest, c.source_deformed, c.source_rest, c.faces, method=method)
    error = np.abs(result - c.source_deformed).max()
    assert error <= 1e-6 * diagonal(c.source_rest)


def test_target_equal_to_source_holds_for_a_deformation_that_moves_every_vertex(tube_case):
    c = tube_case
    moved = bend(c.source_rest, np.radians(50), -1.0, 2.0) + [0.3, -0.2, 0.1]  # nothing static
    t = Transfer(c.source_rest, c.source_rest, c.faces)
    r = t.solve(moved)
    assert r.info.static_vertices == 0
    assert np.abs(r.positions - moved).max() <= 1e-6 * diagonal(c.source_rest)


@pytest.mark.parametrize("method", ["stretch", "deformation_gradient"])
def test_similar_target_gets_the_same_similarity_of_the_source_deformed(tube_case, method):
    c = tube_case
    r = rotation([1, 2, 3], 70)
    scale, shift = 1.7, np.array([3.0, -1.0, 2.0])
    target = scale * c.source_rest @ r.T + shift
    expected = scale * c.source_deformed @ r.T + shift
    result = transfer(c.source_rest, c.source_deformed, target, c.faces, method=method)
    assert np.abs(result - expected).max() <= 1e-6 * diagonal(target)


def test_ratio_zero_gives_the_target_exactly(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    assert np.array_equal(t.solve(c.source_deformed, ratio=0.0).positions, c.target_rest)


def test_result_moves_monotonically_from_target_to_full_transfer_as_ratio_rises(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    ratios = [0.0, 0.25, 0.5, 0.75, 1.0]
    results = [t.solve(c.source_deformed, ratio=a).positions for a in ratios]
    from_target = [np.linalg.norm(x - c.target_rest) for x in results]
    to_full = [np.linalg.norm(x - results[-1]) for x in results]
    assert np.all(np.diff(from_target) > 0)
    assert np.all(np.diff(to_full) < 0)


def test_exaggeration_and_negative_ratios_stay_finite_and_converge(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    full = t.solve(c.source_deformed).positions
    for ratio in (1.5, 2.0, -0.5):
        r = t.solve(c.source_deformed, ratio=ratio)
        assert np.all(np.isfinite(r.positions)) and r.info.converged
    more = t.solve(c.source_deformed, ratio=1.5).positions
    assert np.linalg.norm(more - c.target_rest) > np.linalg.norm(full - c.target_rest)


def test_vertices_the_source_does_not_move_keep_their_target_position_exactly(tube_case):
    c = tube_case
    static = np.all(c.source_deformed == c.source_rest, axis=1)
    assert 0 < static.sum() < len(static)
    for method in ("stretch", "deformation_gradient", "offset"):
        r = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed, method=method)
        assert np.array_equal(r.positions[static], c.target_rest[static]), method
        assert r.info.static_vertices >= static.sum()  # plus those moved below tolerance


def test_keep_static_off_lets_unmoved_vertices_follow(tube_case):
    c = tube_case
    static = np.all(c.source_deformed == c.source_rest, axis=1)
    r = Transfer(c.source_rest, c.target_rest, c.faces, keep_static=False).solve(c.source_deformed)
    assert not np.array_equal(r.positions[static], c.target_rest[static])


def test_pinned_vertices_stay_put_and_soft_pins_stay_between(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    free_run = t.solve(c.source_deformed).positions
    moving = np.flatnonzero(np.linalg.norm(free_run - c.target_rest, axis=1) > 0.5)
    hard = moving[:5]
    r = t.solve(c.source_deformed, pinned=hard)
    assert np.array_equal(r.positions[hard], c.target_rest[hard])
    assert r.info.pinned_vertices == 5
    weights = np.zeros(len(c.target_rest))
    weights[moving] = 0.5
    soft = t.solve(c.source_deformed, pinned=weights).positions
    d_free = np.linalg.norm(free_run[moving] - c.target_rest[moving], axis=1)
    d_soft = np.linalg.norm(soft[moving] - c.target_rest[moving], axis=1)
    assert np.median(d_soft / d_free) < 0.95
    assert np.all(d_soft > 0)


def test_internal_springs_help_on_a_bent_tube(tube_case):
    """Leaving them out lets the bent cross-section flatten: further from the reference."""
    c = tube_case
    errors = {}
    for internal in (True, False):
        x = transfer(c.source_rest, c.source_deformed, c.target_rest, c.faces, internal=internal)
        errors[internal] = np.linalg.norm(x - c.reference, axis=1).mean()
    assert errors[True] < 0.85 * errors[False]


def test_stretch_beats_the_offset_copy_on_the_bent_tube(tube_case):
    c = tube_case
    stretch = transfer(c.source_rest, c.source_deformed, c.target_rest, c.faces)
    offset = transfer(c.source_rest, c.source_deformed, c.target_rest, c.faces, method="offset")
    assert (
        np.linalg.norm(stretch - c.reference, axis=1).mean()
        < 0.8 * np.linalg.norm(offset - c.reference, axis=1).mean()
    )


def test_pure_springs_newton_and_lbfgs_reach_the_same_equilibrium():
    c = bent_tube_case(600, angle_degrees=45)
    opts = dict(regularization=0.0, tolerance=1e-7, max_iterations=3000)
    a = Transfer(c.source_rest, c.target_rest, c.faces, solver="lbfgs", **opts).solve(
        c.source_deformed
    )
    b = Transfer(c.source_rest, c.target_rest, c.faces, solver="newton", **opts).solve(
        c.source_deformed
    )
    assert a.info.converged and b.info.converged
    edge = Transfer(c.source_rest, c.target_rest, c.faces).edge_scale
    assert np.abs(a.positions - b.positions).max() < 0.01 * edge


def test_multigrid_and_factorised_solves_agree():
    c = bent_tube_case(12000)
    runs = {
        mg: Transfer(c.source_rest, c.target_rest, c.faces, multigrid=mg, tolerance=1e-6).solve(
            c.source_deformed
        )
        for mg in (False, True)
    }
    edge = Transfer(c.source_rest, c.target_rest, c.faces, internal=False).edge_scale
    assert runs[True].info.converged and runs[False].info.converged
    assert np.abs(runs[True].positions - runs[False].positions).max() < 0.01 * edge


def test_stiffness_from_target_is_a_working_option(tube_case):
    c = tube_case
    a = Transfer(c.source_rest, c.target_rest, c.faces, stiffness="target").solve(c.source_deformed)
    b = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed)
    assert a.info.converged
    assert 0 < np.abs(a.positions - b.positions).max() < np.abs(b.positions - c.target_rest).max()


def test_diagnostics_report_what_happened(tube_case):
    c = tube_case
    r = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed)
    info = r.info
    assert info.converged and 0 < info.relative_residual <= 1e-4
    assert info.iterations == sum(stage.iterations for stage in info.stages) > 0
    assert info.energy > 0
    assert {"prepare", "guess", "solve", "total"} <= set(info.seconds)
    assert info.inverted_triangles == 0
    assert info.springs["internal"] > 0 and info.springs["bend"] > 0
    as_dict = info.as_dict()
    assert as_dict["stages"][0]["iterations"] == info.iterations


def test_inverted_triangles_are_counted():
    # A flat 6 x 6 grid; mirrored in x, every triangle's normal turns from +z to -z.
    x, y = np.meshgrid(np.arange(6.0), np.arange(6.0), indexing="ij")
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(36)], axis=1)
    i, j = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    a = (i * 6 + j).ravel()
    quads = np.stack([a, a + 6, a + 7, a + 1], axis=1)
    t = Transfer(grid, grid, quads)
    lifted = grid + [0.0, 0.0, 0.1]
    assert t.solve(lifted, method="offset").info.inverted_triangles == 0
    shape = t._prepare_shape(lifted, 1.0)
    assert t.setup.count_inverted(grid * [-1.0, 1.0, 1.0], shape) == len(t.triangles) == 50


def test_the_setup_is_read_through_the_transfer_but_not_written_through_it(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    assert t.springs is t.setup.springs and t.edge_scale == t.setup.edge_scale
    with pytest.raises(AttributeError, match=r"transfer\.setup\.preconditioner_weights"):
        t.preconditioner_weights = np.zeros(len(t.springs.pairs))


def test_a_setup_class_of_its_own_decides_the_frames_every_solve_uses(tube_case):
    # How bench/coordinate_invariance.py measures other rotation fields: nothing turned is
    # the world-axis transfer, to the bit.
    class Unturned(TargetSetup):
        def find_frames(self) -> RotationField:
            n, m = self.n_vertices, len(self.triangles)
            eye = np.eye(3)
            return RotationField(
                np.broadcast_to(eye, (n, 3, 3)),
                np.broadcast_to(eye, (m, 3, 3)),
                np.zeros(n, bool),
                np.zeros(m, bool),
                np.zeros(n),
                1.0,
            )

    class UnturnedTransfer(Transfer):
        setup_class = Unturned

    c = tube_case
    unturned = UnturnedTransfer(c.source_rest, c.target_rest, c.faces)
    world = Transfer(c.source_rest, c.target_rest, c.faces, frames="world")
    assert isinstance(unturned.setup, Unturned) and not unturned.frames.any_turned
    ours = unturned.solve(c.source_deformed)
    assert ours.info.frames == "local" and ours.info.turned_triangles == 0
    assert np.array_equal(ours.positions, world.solve(c.source_deformed).positions)


def test_a_warm_start_is_used_when_it_is_better_than_the_gradient_guess(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-5)
    done = t.solve(c.source_deformed)
    again = t.solve(c.source_deformed, initial=done.positions)
    assert again.info.iterations < done.info.iterations
    assert np.abs(again.positions - done.positions).max() < 0.01 * t.edge_scale
    # A poor warm start (the target itself) is ignored for the better gradient guess.
    poor = t.solve(c.source_deformed, initial=c.target_rest)
    assert poor.info.iterations <= done.info.iterations + 2


def test_a_ratio_step_continues_from_the_previous_result(tube_case):
    # The slider's move: the previous answer's correction and L-BFGS memory carry over.
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-5)
    done = t.solve(c.source_deformed, ratio=1.0)
    cold = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-5)
    expected = cold.solve(c.source_deformed, ratio=0.95)
    step = t.solve(c.source_deformed, ratio=0.95, initial=done.positions, previous=done)
    assert step.info.warm_started
    assert step.info.converged
    assert step.info.iterations < expected.info.iterations
    assert np.abs(step.positions - expected.positions).max() < 0.01 * t.edge_scale


def test_a_solve_can_use_its_own_tolerance(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    quick = t.solve(c.source_deformed, tolerance=1e-3, repair_inversions=False)
    full = t.solve(c.source_deformed)
    assert quick.info.tolerance == 1e-3 and full.info.tolerance == t.options.tolerance
    assert quick.info.converged and quick.info.relative_residual <= 1e-3
    assert quick.info.iterations < full.info.iterations
    assert not any(stage.stage.startswith("repair") for stage in quick.info.stages)
    with pytest.raises(ValueError, match=r"tolerance: expected a number in \(0, 1\), got 0"):
        t.solve(c.source_deformed, tolerance=0)


def test_floating_parts_are_placed_where_the_source_moved_them():
    positions, faces = tube(8, 10)
    moved = positions @ rotation([0, 1, 0], 30).T + [2.0, 0.0, 0.0]
    t = Transfer(positions, positions * 1.2, faces)
    r = t.solve(moved)
    fit = fit_rigid(positions * 1.2, r.positions)
    assert np.allclose(fit.rotation, rotation([0, 1, 0], 30), atol=1e-3)
    assert r.positions.mean(0)[0] > 2.0


def test_a_solve_can_use_its_own_iteration_cap(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-6)
    capped = t.solve(c.source_deformed, max_iterations=3, repair_inversions=False)
    assert capped.info.max_iterations == 3 and capped.info.iterations == 3
    assert not capped.info.converged
    full = t.solve(c.source_deformed)  # the object's own cap again
    assert full.info.max_iterations == t.options.max_iterations and full.info.converged
    for bad in (0, 2.5, float("inf"), True, "10"):
        with pytest.raises(ValueError, match="max_iterations: expected a whole number >= 1"):
            t.solve(c.source_deformed, max_iterations=bad)
