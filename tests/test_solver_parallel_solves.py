# SPDX-License-Identifier: GPL-3.0-or-later
"""Independent shapes solved at once on siblings of one Transfer: the answers do not change."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from procedural_meshes import bend, cross_pose_limb_case, rippled_tube_case

from solver import Transfer


def test_siblings_share_the_setup_and_keep_caches_of_their_own():
    case = cross_pose_limb_case(2000)
    t = Transfer(case.source_rest, case.target_rest, case.faces)
    sibling = t.sibling()
    assert sibling.setup is t.setup and sibling.frames is t.frames
    t.solve(case.source_deformed)
    assert len(t._fixed_sets) == 1 and len(sibling._fixed_sets) == 0


def test_shapes_solved_in_threads_on_siblings_equal_the_sequential_answers():
    case = cross_pose_limb_case(2000)
    rest = case.source_rest
    # Shapes that hold different vertices (other fixed sets), a repeat, and ratios.
    shapes = [(bend(rest, np.radians(a), s, s + 1.0), r) for a, s, r in (
        (40, 3.0, 1.0), (70, 3.5, 1.0), (70, 3.5, 0.5), (90, 2.0, 1.0), (40, 3.0, 1.2),
        (30, 4.0, 1.0), (70, 3.5, 1.0), (60, 2.5, -0.5),
    )]  # fmt: skip
    sequential = Transfer(rest, case.target_rest, case.faces)
    expected = [sequential.solve(shape, ratio=ratio) for shape, ratio in shapes]
    shared = Transfer(rest, case.target_rest, case.faces)
    siblings = [shared.sibling(), shared.sibling()]

    def work(worker):
        return [siblings[worker].solve(s, ratio=r) for s, r in shapes[worker::2]]

    with ThreadPoolExecutor(2) as pool:
        halves = list(pool.map(work, range(2)))
    got = [None] * len(shapes)
    got[0::2], got[1::2] = halves
    for want, have in zip(expected, got, strict=True):
        assert np.array_equal(want.positions, have.positions)
        assert want.info.iterations == have.info.iterations


def test_the_region_found_beside_the_gradient_transfer_gives_the_answer_found_after_it(
    monkeypatch,
):
    """A solve finds the springs' region and its struts on a second thread while the gradient
    transfer runs: the same answer as finding them after it, and an error there reaches the
    caller."""
    from solver import stretch_transfer

    case = rippled_tube_case(2000)
    shape = case.source_deformed
    beside = Transfer(case.source_rest, case.target_rest, case.faces).solve(shape)
    assert beside.info.equilibrium_vertices > 0, "the case must give the springs a region"

    class AfterIt:
        """Runs the function when its result is asked for, after the gradient transfer."""

        def __init__(self, function, *args, early=False):
            self.function, self.args, self.ran = function, args, False
            if early:
                self.args = (self.hand, *args)
            self.handed = None

        def hand(self, value):
            self.handed = value

        def run(self):
            if not self.ran:
                self.ran, self.value = True, self.function(*self.args)

        def early_value(self):
            self.run()
            return self.handed

        def result(self):
            self.run()
            return self.value

        def wait(self):
            pass

    monkeypatch.setattr(stretch_transfer, "_InBackground", AfterIt)
    after = Transfer(case.source_rest, case.target_rest, case.faces).solve(shape)
    assert np.array_equal(beside.positions, after.positions)
    assert beside.info.iterations == after.info.iterations
    monkeypatch.undo()

    failing = Transfer(case.source_rest, case.target_rest, case.faces)

    def broken(jacobians):
        raise FloatingPointError("ambiguity failed")

    monkeypatch.setattr(failing.setup, "ambiguity", broken)
    with pytest.raises(FloatingPointError, match="ambiguity failed"):
        failing.solve(shape)


def test_a_solve_that_fails_while_the_walls_are_made_leaves_no_thread_and_no_trace(monkeypatch):
    """The struts' walls are made on a second thread from a solve's entry: a solve that fails
    before its springs leaves no thread running, and the next solve's answer is a fresh
    Transfer's."""
    import threading

    case = rippled_tube_case(2000)
    shape = case.source_deformed
    fresh = Transfer(case.source_rest, case.target_rest, case.faces).solve(shape)
    t = Transfer(case.source_rest, case.target_rest, case.faces)
    made = threading.Event()
    prepare_casting = t.setup.prepare_casting

    def slow_walls():
        prepare_casting()
        made.set()

    def broken(*args, **kwargs):
        raise FloatingPointError("measuring failed")

    monkeypatch.setattr(t.setup, "prepare_casting", slow_walls)
    monkeypatch.setattr(t.setup, "measure_source", broken)
    threads = threading.active_count()
    with pytest.raises(FloatingPointError, match="measuring failed"):
        t.solve(shape)
    assert made.is_set(), "the failed solve returned before its walls thread ended"
    assert threading.active_count() <= threads
    monkeypatch.undo()
    again = t.solve(shape)
    assert np.array_equal(again.positions, fresh.positions)
