# SPDX-License-Identifier: GPL-3.0-or-later
"""What a transfer must do: identity, similarity, ratio, exact static regions, pins, options."""

import subprocess
import sys

import numpy as np
import pytest
from procedural_meshes import bend, bent_tube_case, rippled_tube_case, tube

from solver import Transfer, transfer
from solver.gradient_ambiguity import AMBIGUITY_RAMP, gradient_ambiguity, may_be_ambiguous
from solver.local_frames import RotationField
from solver.rigid_alignment import fit_rigid
from solver.target_setup import TargetSetup


@pytest.fixture(scope="module")
def tube_case():
    return bent_tube_case(2000)


@pytest.fixture(scope="module")
def rippled():
    """A case whose gradients are ambiguous in its middle: the springs solve there."""
    return rippled_tube_case(1500)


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


def test_pinned_vertices_stay_put(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    free_run = t.solve(c.source_deformed).positions
    moving = np.flatnonzero(np.linalg.norm(free_run - c.target_rest, axis=1) > 0.5)
    hard = moving[:5]
    r = t.solve(c.source_deformed, pinned=hard)
    assert np.array_equal(r.positions[hard], c.target_rest[hard])
    assert r.info.pinned_vertices == 5


@pytest.mark.parametrize("method", ["stretch", "deformation_gradient", "offset"])
def test_a_soft_pin_keeps_its_share_of_the_vertex_at_the_target(rippled, method):
    """Weight w: the vertex moves 1 - w of the way it moves without the soft pins, whatever
    the method; a weight of 0.5 on a whole moving section moves it half way, not nowhere."""
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    free_run = t.solve(c.source_deformed, method=method).positions
    weights = np.zeros(len(c.target_rest))
    section = c.target_rest[:, 2] > 2.5  # the stretched section and all above it
    weights[section] = 0.5
    weights[: len(weights) // 7] = 0.25
    r = t.solve(c.source_deformed, pinned=weights, method=method)
    expected = c.target_rest + (1.0 - weights)[:, None] * (free_run - c.target_rest)
    assert np.abs(r.positions - expected).max() <= 1e-12 * t.setup.size
    assert r.info.soft_pinned_vertices == int(np.count_nonzero(weights))
    moved = np.linalg.norm(r.positions[section] - c.target_rest[section], axis=1)
    full = np.linalg.norm(free_run[section] - c.target_rest[section], axis=1)
    assert np.allclose(moved, 0.5 * full)


def test_internal_springs_help_the_seeds_equilibrium_on_a_bent_tube(tube_case):
    """In the seed's pure equilibrium over the whole mesh, leaving the struts out lets the
    bent cross-section flatten: further from the reference."""
    c = tube_case
    errors = {}
    for internal in (True, False):
        x = transfer(
            c.source_rest,
            c.source_deformed,
            c.target_rest,
            c.faces,
            internal=internal,
            equilibrium="everywhere",
            regularization=0.0,
        )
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
    opts = dict(regularization=0.0, tolerance=1e-9, max_iterations=3000, equilibrium="everywhere")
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
        mg: Transfer(
            c.source_rest,
            c.target_rest,
            c.faces,
            multigrid=mg,
            tolerance=1e-8,
            equilibrium="everywhere",
        ).solve(c.source_deformed)
        for mg in (False, True)
    }
    edge = Transfer(c.source_rest, c.target_rest, c.faces, internal=False).edge_scale
    assert runs[True].info.converged and runs[False].info.converged
    assert np.abs(runs[True].positions - runs[False].positions).max() < 0.01 * edge


def test_stiffness_from_target_is_a_working_option(rippled):
    c = rippled
    a = Transfer(c.source_rest, c.target_rest, c.faces, stiffness="target").solve(c.source_deformed)
    b = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed)
    assert a.info.converged and a.info.equilibrium_vertices > 0
    assert 0 < np.abs(a.positions - b.positions).max() < np.abs(b.positions - c.target_rest).max()


def test_diagnostics_report_what_happened(rippled):
    c = rippled
    r = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed)
    info = r.info
    assert info.converged and info.predicted_move <= info.move_tolerance
    assert info.move_tolerance == info.tolerance * np.linalg.norm(np.ptp(c.target_rest, axis=0))
    assert 0 < info.relative_residual < 1
    assert info.iterations == sum(stage.iterations for stage in info.stages) > 0
    assert info.energy > 0
    assert {"prepare", "guess", "solve", "total"} <= set(info.seconds)
    assert info.inverted_triangles == 0
    assert info.ambiguous_triangles > 0
    assert 0 < info.equilibrium_vertices < info.free_vertices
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
    with pytest.raises(AttributeError, match=r"transfer\.setup\.edge_scale"):
        t.edge_scale = 1.0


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


def test_a_warm_start_is_used_when_it_is_better_than_the_gradient_guess(rippled):
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-8)
    done = t.solve(c.source_deformed)
    again = t.solve(c.source_deformed, initial=done.positions)
    assert again.info.warm_started and again.info.iterations < done.info.iterations
    assert np.abs(again.positions - done.positions).max() < 0.01 * t.edge_scale
    # A poor warm start (the target itself) is ignored for the better gradient transfer.
    poor = t.solve(c.source_deformed, initial=c.target_rest)
    assert not poor.info.warm_started
    assert np.array_equal(poor.positions, done.positions)


def test_a_ratio_step_continues_from_the_previous_result(rippled):
    # The slider's move: the previous answer's correction and L-BFGS memory carry over.
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-8)
    done = t.solve(c.source_deformed, ratio=1.0)
    cold = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-8)
    expected = cold.solve(c.source_deformed, ratio=0.97)
    step = t.solve(c.source_deformed, ratio=0.97, initial=done.positions, previous=done)
    assert step.info.warm_started
    assert step.info.converged
    assert step.info.iterations < expected.info.iterations
    assert np.abs(step.positions - expected.positions).max() < 0.01 * t.edge_scale


def test_a_solve_can_use_its_own_tolerance(rippled):
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    quick = t.solve(c.source_deformed, tolerance=1e-3, repair_inversions=False)
    full = t.solve(c.source_deformed)
    assert quick.info.tolerance == 1e-3 and full.info.tolerance == t.options.tolerance
    assert quick.info.converged and quick.info.predicted_move <= 1e-3 * t.setup.size
    assert quick.info.iterations < full.info.iterations
    assert not any(stage.stage.startswith("repair") for stage in quick.info.stages)
    with pytest.raises(ValueError, match=r"tolerance: expected a number in \(0, 1\), got 0"):
        t.solve(c.source_deformed, tolerance=0)


def test_the_default_stopping_rule_stops_within_a_hundredth_of_an_edge_of_the_end(rippled):
    """No vertex is predicted to move further than the tolerance's share of the size: on this
    case the answer is then within 1% of a mean edge of a solve run as far as round-off
    allows, in fewer iterations."""
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces, max_iterations=5000)
    default = t.solve(c.source_deformed, repair_inversions=False)
    tight = t.solve(c.source_deformed, tolerance=1e-8, repair_inversions=False)
    assert default.info.converged and tight.info.converged
    assert np.abs(default.positions - tight.positions).max() < 0.01 * t.edge_scale
    assert default.info.iterations < tight.info.iterations
    # Looser, further: the rule is what stops the solve.
    loose = t.solve(c.source_deformed, tolerance=1e-3, repair_inversions=False)
    assert np.abs(loose.positions - tight.positions).max() > 0.01 * t.edge_scale


def test_floating_parts_are_placed_where_the_source_moved_them():
    positions, faces = tube(8, 10)
    moved = positions @ rotation([0, 1, 0], 30).T + [2.0, 0.0, 0.0]
    t = Transfer(positions, positions * 1.2, faces)
    r = t.solve(moved)
    fit = fit_rigid(positions * 1.2, r.positions)
    assert np.allclose(fit.rotation, rotation([0, 1, 0], 30), atol=1e-3)
    assert r.positions.mean(0)[0] > 2.0


def test_a_solve_can_use_its_own_iteration_cap(rippled):
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces, tolerance=1e-8)
    capped = t.solve(c.source_deformed, max_iterations=3, repair_inversions=False)
    assert capped.info.max_iterations == 3 and capped.info.iterations == 3
    assert not capped.info.converged
    full = t.solve(c.source_deformed)  # the object's own cap again
    assert full.info.max_iterations == t.options.max_iterations and full.info.converged
    for bad in (0, 2.5, float("inf"), True, "10"):
        with pytest.raises(ValueError, match="max_iterations: expected a whole number >= 1"):
            t.solve(c.source_deformed, max_iterations=bad)


# -- where the springs act -----------------------------------------------------------------------


def test_the_springs_solve_where_the_gradients_are_ambiguous_and_nowhere_else(rippled):
    """Every vertex outside the region keeps the gradient transfer's position, to the bit;
    inside, the springs' equilibrium has lower energy than the gradient transfer there."""
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    r = t.solve(c.source_deformed)
    guess = t.solve(c.source_deformed, method="local_deformation_gradient").positions
    moved = np.any(r.positions != guess, axis=1)
    assert 0 < moved.sum() <= r.info.equilibrium_vertices < 0.5 * len(guess)
    shape = t._prepare_shape(c.source_deformed, 1.0, t.frames)
    ambiguity = t.setup.ambiguity(shape.jacobians)
    seeds = ambiguity > 1.5
    assert seeds.sum() == r.info.ambiguous_triangles > 0
    # The moved vertices lie around the seeds (4 rings), not anywhere else.
    near = np.zeros(len(guess), bool)
    near[t.triangles[seeds].ravel()] = True
    assert not np.any(moved & ~t.mesh.grow(near, 4))
    assert r.info.energy > 0 and r.info.stages[0].iterations > 0


def test_where_no_gradient_is_ambiguous_the_answer_is_the_gradient_transfer(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    r = t.solve(c.source_deformed)
    guess = t.solve(c.source_deformed, method="local_deformation_gradient")
    assert r.info.equilibrium_vertices == 0 and r.info.iterations == 0
    assert np.array_equal(r.positions, guess.positions)


def test_a_pair_whose_shapes_need_no_springs_never_makes_the_whole_meshs(tube_case, rippled):
    # Later solves of a pair gather their springs from the whole mesh's, made once; a pair
    # whose shapes leave the springs nothing to solve has no use for them.
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    for ratio in (1.0, 0.5, 1.0):
        assert t.solve(c.source_deformed, ratio=ratio).info.equilibrium_vertices == 0
    assert not t.setup.target_springs.has_whole_surface
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    for _ in range(2):
        t.forget_shapes()
        assert t.solve(c.source_deformed).info.equilibrium_vertices > 0
    assert t.setup.target_springs.has_whole_surface


def test_the_ambiguity_does_not_depend_on_how_the_target_stands(rippled):
    c = rippled
    turn = rotation([1, -2, 0.5], 80)
    values = []
    for target in (c.target_rest, c.target_rest @ turn.T + [4.0, 1.0, -2.0]):
        t = Transfer(c.source_rest, target, c.faces)
        shape = t._prepare_shape(c.source_deformed, 1.0, t.frames)
        values.append(t.setup.ambiguity(shape.jacobians))
    assert np.abs(values[0] - values[1]).max() < 1e-9
    assert values[0].max() > 1.5


def test_gradients_near_the_identity_are_never_ambiguous_whatever_the_rotation():
    """The bound that spares most triangles their own rotation holds: a gradient judged unable
    to reach the ramp stays below it under any rotation."""
    rng = np.random.default_rng(7)
    jacobians = np.eye(3) + rng.normal(size=(4000, 3, 3)) * rng.uniform(0, 0.2, (4000, 1, 1))
    rotations = np.array([rotation(rng.normal(size=3), rng.uniform(0, 180)) for _ in range(4000)])
    ambiguity = gradient_ambiguity(jacobians, rotations)
    spared = ~may_be_ambiguous(jacobians)
    assert 100 < spared.sum() < 3900
    assert ambiguity[spared].max() < AMBIGUITY_RAMP[0]


def test_the_same_shape_gives_the_same_answer_whatever_was_solved_before(rippled, tube_case):
    c = rippled
    t = Transfer(c.source_rest, c.target_rest, c.faces)
    first = t.solve(c.source_deformed).positions
    t.solve(c.source_deformed, ratio=0.6)
    t.solve(c.source_deformed * 1.01)
    t.solve(c.source_deformed, pinned=np.arange(20))
    again = t.solve(c.source_deformed).positions
    fresh = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed).positions
    sibling = t.sibling().solve(c.source_deformed).positions
    assert np.array_equal(first, again)
    assert np.array_equal(first, fresh)
    assert np.array_equal(first, sibling)


_DIGEST_SCRIPT = """
import hashlib, sys
sys.path[:0] = [{root!r}, {bench!r}]
from procedural_meshes import rippled_tube_case
from solver import Transfer
c = rippled_tube_case(1500)
r = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed)
print(hashlib.sha256(r.positions.tobytes()).hexdigest())
"""


def test_the_same_shape_gives_the_same_answer_in_another_process(rippled):
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = _DIGEST_SCRIPT.format(root=str(root), bench=str(root / "bench"))
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout.split()[-1]
    c = rippled
    here = Transfer(c.source_rest, c.target_rest, c.faces).solve(c.source_deformed).positions
    assert out == hashlib.sha256(here.tobytes()).hexdigest()


def test_the_seeds_equilibrium_everywhere_is_kept_for_comparisons(tube_case):
    c = tube_case
    t = Transfer(c.source_rest, c.target_rest, c.faces, equilibrium="everywhere")
    r = t.solve(c.source_deformed)
    assert r.info.converged and r.info.equilibrium_vertices == r.info.free_vertices > 0
    guess = t.solve(c.source_deformed, method="local_deformation_gradient").positions
    assert np.abs(r.positions - guess).max() > 0.01 * t.edge_scale
    with pytest.raises(ValueError, match="equilibrium: expected 'ambiguous' or 'everywhere'"):
        Transfer(c.source_rest, c.target_rest, c.faces, equilibrium="somewhere")
