# SPDX-License-Identifier: GPL-3.0-or-later
"""Solves in worker processes: the answers of a Transfer here, bitwise, and its errors."""

import numpy as np
import pytest
from procedural_meshes import bend, cross_pose_limb_case, tube

from solver import Polygons, Transfer
from solver.solve_processes import SolveProcess, WorkerError
from solver.surface_correspondence import UncoveredTargetError


@pytest.fixture
def worker():
    process = SolveProcess()
    yield process
    process.close()


def test_a_worker_process_answers_bitwise_what_a_transfer_here_answers(worker):
    case = cross_pose_limb_case(2000)
    rest = case.source_rest
    shapes = [(bend(rest, np.radians(a), s, s + 1.0), r) for a, s, r in (
        (40, 3.0, 1.0), (70, 3.5, 0.5), (90, 2.0, 1.0), (60, 2.5, -0.5),
    )]  # fmt: skip
    here = Transfer(rest, case.target_rest, case.faces)
    there = worker.transfer("limb", rest, case.target_rest, case.faces)
    for shape, ratio in shapes:
        want, have = here.solve(shape, ratio=ratio), there.solve(shape, ratio=ratio)
        assert np.array_equal(want.positions, have.positions)
        assert want.info.iterations == have.info.iterations
        assert type(have) is type(want)  # the worker's result is read as this package's class


def test_a_worker_raises_the_solvers_own_errors_and_goes_on(worker):
    case = cross_pose_limb_case(500)
    there = worker.transfer(1, case.source_rest, case.target_rest, case.faces)
    with pytest.raises(ValueError, match=r"expected shape \(\d+, 3\)"):
        there.solve(np.zeros((5, 3)))
    broken = worker.transfer(2, case.source_rest, case.target_rest[:10], case.faces)
    with pytest.raises(ValueError, match="target_rest"):  # the setup's error, at its first solve
        broken.solve(case.source_deformed)
    assert np.isfinite(there.solve(case.source_deformed).positions).all()


def test_a_worker_raises_the_solvers_own_error_classes(worker):
    """Not only ValueError itself: a subclass the caller tells apart comes back as itself."""
    source, faces = tube(20, 12)
    one, one_faces = tube(20, 12)
    two = np.vstack([one, one + [3.0, 0.0, 0.0]])  # two tubes: the source covers one
    sizes = np.concatenate([one_faces.sizes, one_faces.sizes])
    indices = np.concatenate([one_faces.indices, one_faces.indices + len(one)])
    there = worker.transfer(1, source, two, faces, target_faces=Polygons(sizes, indices))
    with pytest.raises(UncoveredTargetError, match="does not cover the target"):
        there.solve(source)


def test_a_worker_that_ended_is_a_worker_error_not_a_hang():
    process = SolveProcess()
    case = cross_pose_limb_case(500)
    there = process.transfer(1, case.source_rest, case.target_rest, case.faces)
    process._process.kill()
    with pytest.raises(WorkerError, match="exit code"):
        there.solve(case.source_deformed)
    process.close()


def test_a_worker_leaves_when_its_caller_stops_asking():
    process = SolveProcess()
    process.close()
    assert process._process.returncode == 0  # it left by itself, at the end of its input
