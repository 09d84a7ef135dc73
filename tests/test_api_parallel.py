# SPDX-License-Identifier: GPL-3.0-or-later
"""Many keys and targets at once: the same keys on any number of workers; cancelling writes
nothing."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture
def heads(scenes):
    """A source with four keys and three targets."""
    source, target = scenes.head_pair("Head", "One")
    rest = scenes.positions(source)
    for name, strength in (("Smile", 0.3), ("Frown", -0.3), ("Puff", 0.15), ("Squint", -0.1)):
        scenes.add_shape_key(source, name, scenes.smooth_deformation(rest, strength))
    targets = [target]
    for name, amount in (("Two", -0.1), ("Three", 0.05)):
        other = scenes.copy_object(source, name)
        other.shape_key_clear()
        scenes.set_positions(other, scenes.resculpt(rest, amount))
        targets.append(other)
    return source, targets


def test_keys_solved_on_two_workers_equal_those_solved_on_one(api, heads):
    source, targets = heads
    plan = api.plan_all_shape_keys(source, targets)
    assert plan.total == 12
    one = plan.solve(workers=1)
    calls = []
    two = plan.solve(workers=2, progress=lambda done, total, what: calls.append(done))
    assert [(p.target.name, p.name) for p in one] == [(p.target.name, p.name) for p in two]
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a.local_positions, b.local_positions)
        assert a.info.iterations == b.info.iterations
    assert calls == sorted(calls) and calls[-1] == 12  # counts up to every key


def test_keys_solved_on_worker_processes_equal_those_solved_here(api, heads):
    source, targets = heads
    plan = api.plan_all_shape_keys(source, targets)
    one = plan.solve(workers=1)
    calls = []
    two = plan.solve(
        workers=2, processes=True, progress=lambda done, total, what: calls.append(done)
    )
    assert [(p.target.name, p.name) for p in one] == [(p.target.name, p.name) for p in two]
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a.local_positions, b.local_positions)
        assert a.info.iterations == b.info.iterations
    assert calls == sorted(calls) and calls[-1] == 12


def test_a_worker_process_that_dies_fails_the_transfer_with_the_projects_error(api, heads):
    """A worker killed (out of memory, by hand) is a failed solve in the project's own terms."""
    import sys

    source, targets = heads
    api.start_solve_processes(2)
    started = sys.modules[api.__package__ + ".blender_data.parallel_solves"]._started
    assert started  # the solve below takes these
    for process in started:
        process._process.kill()
    plan = api.plan_all_shape_keys(source, targets)
    with pytest.raises(api.NotConvergedError, match="solve process ended"):
        plan.solve(workers=2, processes=True)
    assert not started


def test_a_single_key_onto_several_targets_at_once(api, heads, scenes):
    source, targets = heads
    pending = api.plan_shape_key(source, "Smile", targets).solve(workers=2)
    outcomes = api.write_shape_keys(pending)
    assert [o.target.name for o in outcomes] == ["One", "Two", "Three"]
    for outcome in outcomes:
        alone = api.compute_shape_key(source, "Smile", outcome.target, name="Alone")
        assert np.array_equal(alone.local_positions, scenes.key_positions(outcome.target, "Smile"))


def test_a_cancelled_transfer_writes_nothing(api, heads):
    source, targets = heads
    running = api.plan_all_shape_keys(source, targets).start(workers=2)
    running.cancel()
    assert running.done < running.total  # keys not started were dropped
    for target in targets:
        assert target.data.shape_keys is None  # nothing was written
    # The keys already being solved finish unseen: wait for them, so that their pairs' setups
    # do not land in the cache while a later test counts what it builds.
    deadline = time.monotonic() + 60
    while not running.finished and time.monotonic() < deadline:
        time.sleep(0.05)
    assert running.finished


def test_the_default_number_of_workers_stays_within_the_cores_and_the_memory(api):
    import os

    cores = os.cpu_count() or 1
    assert 1 <= api.default_workers(13_380) <= cores
    assert api.default_workers(10**12) == 1  # no memory holds two such workers
