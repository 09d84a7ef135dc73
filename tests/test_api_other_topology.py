# SPDX-License-Identifier: GPL-3.0-or-later
"""A target of its own topology in Blender: refused unless Other Topology is on, then bent as
the source is, through the correspondence found from geometry."""

from __future__ import annotations

import numpy as np
import pytest
from procedural_meshes import bend, tube

pytestmark = pytest.mark.blender


def thicker(z, angle):
    return 0.6 + 0.05 * np.sin(z), 0.5 + 0.0 * angle


@pytest.fixture
def tubes(scenes):
    """A source tube with a bend key, and a broader tube of its own vertices and faces."""
    rest, faces = tube(40, 24)
    source = scenes.mesh_object("Limb", rest, faces.sizes, faces.indices)
    scenes.add_shape_key(source, "Bend", bend(rest, np.radians(70), 1.5, 2.5))
    scenes.add_shape_key(source, "Curl", bend(rest, np.radians(40), 2.0, 3.5))
    other, other_faces = tube(31, 17, profile=thicker)
    target = scenes.mesh_object("Proxy", other, other_faces.sizes, other_faces.indices)
    return source, target


def test_a_target_of_other_topology_is_refused_with_what_to_turn_on(api, tubes):
    source, target = tubes
    with pytest.raises(api.MismatchError, match="turn on Other Topology"):
        api.transfer_shape_key(source, "Bend", target)
    assert target.data.shape_keys is None
    assert "turn on Other Topology" in api.transfer_problem(source, [target], "Bend")
    assert api.transfer_problem(source, [target], "Bend", other_topology=True) is None


def test_with_other_topology_the_target_bends_as_the_source_does(api, scenes, tubes):
    source, target = tubes
    outcome = api.transfer_shape_key(source, "Bend", target, other_topology=True)
    assert any("its own topology" in w for w in outcome.warnings)
    rest = scenes.positions(target)
    result = scenes.key_positions(target, "Bend")
    reference = bend(rest, np.radians(70), 1.5, 2.5)
    error = np.sqrt(np.mean(np.sum((result - reference) ** 2, axis=1)))
    motion = np.sqrt(np.mean(np.sum((reference - rest) ** 2, axis=1)))
    assert error / motion < 0.05
    # On a worker process too, as batch.py solves: the same keys, bitwise.
    plan = api.plan_all_shape_keys(source, [target], other_topology=True, replace=True)
    here, there = plan.solve(workers=1), plan.solve(workers=2, processes=True)
    assert [p.name for p in there] == ["Bend", "Curl"]
    for a, b in zip(here, there, strict=True):
        assert np.array_equal(a.local_positions, b.local_positions)
    assert np.array_equal(here[0].local_positions, result.astype(np.float32))
