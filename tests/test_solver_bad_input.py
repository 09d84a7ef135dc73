# SPDX-License-Identifier: GPL-3.0-or-later
"""Bad input raises ValueError naming the problem, or is handled and counted; never NaN."""

import dataclasses

import numpy as np
import pytest
from procedural_meshes import tube

from solver import Transfer, TransferOptions, transfer


@pytest.fixture(scope="module")
def mesh():
    positions, faces = tube(6, 8)
    quads = faces.indices[: 4 * 5 * 8].reshape(-1, 4)
    return positions, quads


def test_wrong_shape_of_positions_names_expected_and_actual(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"target_rest: expected shape \(50, 3\).*\(50, 2\)"):
        Transfer(v, v[:, :2], f)
    with pytest.raises(ValueError, match=r"source_rest: expected shape \(n, 3\), got \(150,\)"):
        Transfer(v.ravel(), v, f)


def test_vertex_count_mismatch_names_both_counts(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match=r"target_rest: expected shape \(50, 3\).*got \(49, 3\)"):
        Transfer(v, v[:-1], f)
    t = Transfer(v, v, f)
    with pytest.raises(ValueError, match=r"source_deformed: expected shape \(50, 3\).*\(51, 3\)"):
        t.solve(np.vstack([v, [[0, 0, 0]]]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_and_inf_are_refused_with_the_vertex(mesh, bad):
    v, f = mesh
    w = v.copy()
    w[7, 1] = bad
    with pytest.raises(ValueError, match=r"source_deformed: 1 vertices have NaN or infinite.*7"):
        Transfer(v, v, f).solve(w)
    with pytest.raises(ValueError, match="target_rest: 1 vertices have NaN or infinite"):
        Transfer(v, w, f)


def test_face_indices_out_of_range(mesh):
    v, f = mesh
    g = f.copy()
    g[3, 2] = 50
    with pytest.raises(ValueError, match=r"faces: vertex indices must lie in \[0, 49\].*found 50"):
        Transfer(v, v, g)
    g[3, 2] = -1
    with pytest.raises(ValueError, match="found -1"):
        Transfer(v, v, g)


def test_faces_must_be_integers_with_three_corners(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match="integer vertex indices, got dtype float64"):
        Transfer(v, v, f.astype(float))
    with pytest.raises(ValueError, match="polygon 1 has 2"):
        Transfer(v, v, [[0, 1, 2], [3, 4]])
    with pytest.raises(ValueError, match="expected at least one polygon"):
        Transfer(v, v, np.zeros((0, 3), dtype=int))
    with pytest.raises(ValueError, match="all 1 polygons are degenerate"):
        Transfer(v, v, [[0, 0, 1]])


def test_degenerate_faces_are_dropped_and_counted(mesh):
    v, f = mesh
    faces = [*f.tolist(), [0, 0, 1], [1, 2, 2, 1]]
    r = Transfer(v, v * 1.1, faces).solve(v * [1.0, 1.0, 1.3])
    assert r.info.degenerate_polygons == 2
    assert np.all(np.isfinite(r.positions))


def test_zero_area_triangles_are_counted_not_fatal(mesh):
    v, f = mesh
    w = v.copy()
    w[f[0, 1]] = 0.5 * (w[f[0, 0]] + w[f[0, 2]])  # fan triangle (0, 1, 2) of the quad: flat
    r = Transfer(v, w, f).solve(v * [1.0, 1.0, 1.3])
    assert r.info.degenerate_triangles >= 1
    assert np.all(np.isfinite(r.positions))


def test_zero_length_edges_in_the_source_are_handled_and_counted(mesh):
    v, f = mesh
    s = v.copy()
    s[f[0, 1]] = s[f[0, 0]]  # a welded-but-not-merged pair: stretch ratio undefined
    deformed = s * [1.0, 1.0, 1.3]
    # Counted among the springs a solve feels: over the whole mesh here.
    r = Transfer(s, v, f, equilibrium="everywhere").solve(deformed)
    assert r.info.zero_length_springs >= 1
    assert any("zero length in the source" in w for w in r.info.warnings)
    assert np.all(np.isfinite(r.positions))


def test_ratio_must_be_finite_and_within_the_slider_range(mesh):
    v, f = mesh
    t = Transfer(v, v, f)
    for bad in (np.nan, 11.0, -10.5, "a lot"):
        with pytest.raises(ValueError, match="ratio"):
            t.solve(v, ratio=bad)


def test_bad_pins_and_options(mesh):
    v, f = mesh
    t = Transfer(v, v, f)
    with pytest.raises(ValueError, match=r"pinned: vertex indices must lie in \[0, 49\]"):
        t.solve(v, pinned=[3, 60])
    with pytest.raises(ValueError, match=r"pinned: weights need shape \(50,\)"):
        t.solve(v, pinned=np.ones(10))
    with pytest.raises(ValueError, match=r"pinned: weights must be finite and lie in \[0, 1\]"):
        t.solve(v, pinned=np.full(50, 1.5))
    with pytest.raises(ValueError, match="method: expected one of"):
        t.solve(v, method="magic")
    with pytest.raises(ValueError, match="stiffness"):
        Transfer(v, v, f, stiffness="soft")
    with pytest.raises(ValueError, match="regularization"):
        Transfer(v, v, f, regularization=-1.0)
    with pytest.raises(ValueError, match="tolerance"):
        Transfer(v, v, f, tolerance=0.0)


def test_loose_vertices_follow_the_source_offset(mesh):
    v, f = mesh
    extra = np.vstack([v, [[5.0, 5.0, 5.0]]])
    deformed = extra * [1.0, 1.0, 1.2]
    x = transfer(extra, deformed, extra, f)
    assert np.allclose(x[-1], deformed[-1])


def test_separate_parts_each_get_a_sensible_placement(mesh):
    v, f = mesh
    two = np.vstack([v, v + [3.0, 0.0, 0.0]])
    faces = np.vstack([f, f + len(v)])
    deformed = two.copy()
    deformed[len(v) :] += [0.0, 1.0, 0.0]  # the second part moves rigidly, the first not at all
    r = Transfer(two, two, faces).solve(deformed)
    assert r.info.parts == 6  # two tubes and, without caps, their four loose centre vertices
    assert r.info.converged
    assert np.abs(r.positions - deformed).max() < 1e-6


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("max_iterations", np.inf, r"max_iterations: expected a whole number >= 1, got inf"),
        ("max_iterations", 2.5, r"max_iterations: expected a whole number >= 1, got 2.5"),
        ("max_iterations", "100", r"max_iterations: expected a whole number >= 1, got '100'"),
        ("regularization", "0.1", r"regularization: expected a number >= 0, got '0.1'"),
        ("regularization", True, r"regularization: expected a number >= 0, got True"),
        ("tolerance", "1e-5", r"tolerance: expected a number in \(0, 1\), got '1e-5'"),
        ("static_tolerance", "0", r"static_tolerance: expected a number >= 0, got '0'"),
        ("max_seconds", 0.0, r"max_seconds: expected a number > 0 \(inf for no limit\), got 0.0"),
        ("max_seconds", np.nan, r"max_seconds: expected a number > 0 .*, got nan"),
        ("bending", "yes", r"bending: expected True or False \(a bool; 0, 1 and strings"),
        ("internal", 1, r"internal: expected True or False .*, got 1"),
        ("keep_static", "no", r"keep_static: expected True or False .*, got 'no'"),
        ("repair_inversions", None, r"repair_inversions: expected True or False .*, got None"),
        ("multigrid", "on", r"multigrid: expected 'auto', True or False, got 'on'"),
        ("multigrid", 1, r"multigrid: expected 'auto', True or False, got 1"),
        ("solver", None, r"solver: expected 'lbfgs' or 'newton', got None"),
    ],
)
def test_options_of_the_wrong_type_are_refused_naming_the_option(mesh, option, value, message):
    v, f = mesh
    with pytest.raises(ValueError, match=message):
        Transfer(v, v, f, **{option: value})


def test_checked_options_are_kept_read_only_as_plain_values(mesh):
    v, f = mesh
    numpy_types = dict(max_iterations=np.int64(50), multigrid=np.True_, bending=np.False_)
    t = Transfer(v, v, f, regularization=0, **numpy_types)
    options = t.options
    assert isinstance(options, TransferOptions)
    assert options.max_iterations == 50 and type(options.max_iterations) is int
    assert options.regularization == 0.0 and type(options.regularization) is float
    assert options.multigrid is True and options.bending is False
    assert t.springs.counts()["bend"] == 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.tolerance = 1e-6


def test_a_solve_refuses_its_own_options_of_the_wrong_type(mesh):
    v, f = mesh
    t = Transfer(v, v, f)
    with pytest.raises(ValueError, match=r"tolerance: expected a number in \(0, 1\), got '1e-3'"):
        t.solve(v, tolerance="1e-3")
    with pytest.raises(ValueError, match=r"repair_inversions: expected True or False .*, got 0"):
        t.solve(v, repair_inversions=0)


def test_coordinates_too_large_to_factorise_are_refused_naming_the_array_and_bound(mesh):
    v, f = mesh
    stretch = [1.0, 1.0, 1.3]
    # Below the bound a uniformly scaled problem is solved as it is at unit scale.
    big = 1e70
    scaled = Transfer(v * big, v * big, f).solve(v * big * stretch)
    unit = Transfer(v, v, f).solve(v * stretch)
    assert np.allclose(scaled.positions / big, unit.positions, rtol=0, atol=1e-9)
    bound = r"beyond \+-1.2e\+74 .*too large to factorise"
    with pytest.raises(ValueError, match=rf"target_rest: \d+ vertices have coordinates {bound}"):
        Transfer(v, v * 1e78, f)
    t = Transfer(v, v, f)
    with pytest.raises(ValueError, match=rf"source_deformed: .*{bound}"):
        t.solve(v * 1e200)
    with pytest.raises(ValueError, match=rf"initial: .*{bound}"):
        t.solve(v * stretch, initial=v * 1e300)


def test_an_integer_array_of_zeros_and_ones_per_vertex_is_read_as_a_mask(mesh):
    v, f = mesh
    t = Transfer(v, v, f)
    deformed = v * [1.2, 1.0, 1.3]
    mask = np.zeros(len(v), dtype=bool)
    mask[[3, 17, 40]] = True
    as_mask = t.solve(deformed, pinned=mask)
    for ints in (mask.astype(int), mask.astype(np.uint8), mask.astype(int).tolist()):
        r = t.solve(deformed, pinned=ints)
        assert r.info.pinned_vertices == 3
        np.testing.assert_array_equal(r.positions, as_mask.positions)
    # Shorter integer arrays stay vertex indices, 0 and 1 among them.
    assert t.solve(deformed, pinned=[0, 1]).info.pinned_vertices == 2
    assert t.solve(deformed, pinned=np.arange(len(v))).info.pinned_vertices == len(v)
