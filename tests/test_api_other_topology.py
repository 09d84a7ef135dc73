# SPDX-License-Identifier: GPL-3.0-or-later
"""A target of its own topology in Blender: refused unless Other Topology is on, then bent as
the source is, through the correspondence found from geometry."""

from __future__ import annotations

import numpy as np
import pytest
from procedural_meshes import bend, bump, tube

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


def side(rest, angle):
    """The vertices of the tube's side facing ``angle`` (a line along it)."""
    apart = np.abs(np.angle(np.exp(1j * (np.arctan2(rest[:, 1], rest[:, 0]) - angle))))
    radius = np.hypot(rest[:, 0], rest[:, 1])
    return np.flatnonzero((apart < 0.2) & (radius > 0.4))


@pytest.fixture
def turned_tubes(scenes):
    """A source tube with a bump key and a target tube of its own mesh turned a quarter about
    its axis, with landmark groups saying which side is which (and a deform group on both)."""
    rest, faces = tube(40, 24)
    source = scenes.mesh_object("Limb", rest, faces.sizes, faces.indices)
    scenes.add_shape_key(source, "Bump", bump(rest, 0.0))
    other, other_faces = tube(31, 17)
    other = other[:, [1, 0, 2]] * [-1.0, 1.0, 1.0]  # a quarter turn: +x becomes +y
    target = scenes.mesh_object("Proxy", other, other_faces.sizes, other_faces.indices)
    for name, angle in (("Front", 0.0), ("Left", np.pi / 2), ("Back", np.pi)):
        for ob, shape, turn in ((source, rest, 0.0), (target, other, np.pi / 2)):
            group = ob.vertex_groups.new(name=f"Landmark{name}")
            group.add(side(shape, angle + turn).tolist(), 1.0, "REPLACE")
    for ob in (source, target):
        ob.vertex_groups.new(name="jaw").add([0, 1], 1.0, "REPLACE")
    return source, target


def test_landmark_groups_on_both_meshes_turn_the_transfer_onto_the_side_they_name(
    api, scenes, turned_tubes
):
    source, target = turned_tubes
    assert api.landmark_groups(source, target) == ["LandmarkBack", "LandmarkFront", "LandmarkLeft"]
    api.transfer_shape_key(source, "Bump", target, other_topology=True)
    rest = scenes.positions(target)
    moved = np.linalg.norm(scenes.key_positions(target, "Bump") - rest, axis=1)
    peak = rest[np.argmax(moved)]
    assert peak[1] > 0.45 and abs(peak[0]) < 0.1  # the target's +y side, as the groups say
    # Without the groups the surfaces, the same, put the bump on the source's own side.
    for name in api.landmark_groups(source, target):
        target.vertex_groups.remove(target.vertex_groups[name])
    api.transfer_shape_key(source, "Bump", target, other_topology=True, replace=True)
    moved = np.linalg.norm(scenes.key_positions(target, "Bump") - rest, axis=1)
    assert rest[np.argmax(moved)][0] > 0.45


def test_an_empty_landmark_group_is_refused_by_name_and_nothing_is_written(api, turned_tubes):
    source, target = turned_tubes
    target.vertex_groups["LandmarkLeft"].remove(list(range(len(target.data.vertices))))
    with pytest.raises(api.MissingInputError, match="'LandmarkLeft' has no vertices on 'Proxy'"):
        api.transfer_shape_key(source, "Bump", target, other_topology=True)
    assert target.data.shape_keys is None


def test_landmarks_given_as_indices_are_the_groups_the_transfer_reads(api, scenes, turned_tubes):
    source, target = turned_tubes
    api.transfer_shape_key(source, "Bump", target, other_topology=True)
    by_groups = scenes.key_positions(target, "Bump")
    members = {}
    for name in api.landmark_groups(source, target):
        for ob in (source, target):
            group = ob.vertex_groups[name]
            members[ob, name] = [
                v.index for v in ob.data.vertices if any(g.group == group.index for g in v.groups)
            ]
            ob.vertex_groups.remove(group)
    assert api.landmark_groups(source, target) == []
    for name in ("Back", "LandmarkFront", "Left"):
        full = name if name.startswith("Landmark") else "Landmark" + name
        written = api.set_landmark(
            source, target, name, members[source, full], np.array(members[target, full])
        )
        assert written == full
    api.transfer_shape_key(source, "Bump", target, other_topology=True, replace=True)
    assert np.array_equal(scenes.key_positions(target, "Bump"), by_groups)


@pytest.mark.parametrize(
    "source_vertices, target_vertices, message",
    [
        ([0, 1], [10**6], "'Proxy' has vertices 0 to"),
        ([-1], [0], "'Limb' has vertices 0 to"),
        ([], [0], "expected one or more vertex indices of 'Limb'"),
        ([0.5], [0], "expected one or more vertex indices of 'Limb'"),
        ([0], [[0, 1]], "expected one or more vertex indices of 'Proxy'"),
    ],
)
def test_bad_landmark_indices_are_refused_by_name_and_nothing_is_written(
    api, turned_tubes, source_vertices, target_vertices, message
):
    source, target = turned_tubes
    before = {ob: [g.name for g in ob.vertex_groups] for ob in (source, target)}
    with pytest.raises(api.BadOptionError, match=message):
        api.set_landmark(source, target, "Chin", source_vertices, target_vertices)
    assert {ob: [g.name for g in ob.vertex_groups] for ob in (source, target)} == before


def test_two_landmark_names_that_are_one_group_are_refused_and_nothing_is_written(
    api, turned_tubes
):
    # A landmark's group is its name with the prefix before it, unless it starts so.
    source, target = turned_tubes
    before = {ob: [g.name for g in ob.vertex_groups] for ob in (source, target)}
    pairs = {"Chin": ([0], [0]), "LandmarkChin": ([1], [1])}
    with pytest.raises(api.BadOptionError, match=r"'Chin' and 'LandmarkChin'.*'LandmarkChin'"):
        api.set_landmarks(source, target, pairs)
    assert {ob: [g.name for g in ob.vertex_groups] for ob in (source, target)} == before
    with pytest.raises(api.BadOptionError, match="are one object"):
        api.set_landmarks(source, source, {"Chin": ([0], [0])})


def test_the_panel_says_a_target_has_its_own_topology_and_names_its_landmarks(scenes, turned_tubes):
    from types import SimpleNamespace
    from unittest.mock import MagicMock

    bpy = scenes.bpy
    source, target = turned_tubes
    settings = bpy.context.scene.stretch_transfer
    settings.source, settings.target = source, target

    def labels() -> list[str]:
        layout = MagicMock()
        bpy.types.VIEW3D_PT_stretch_transfer_options.draw(
            SimpleNamespace(layout=layout), bpy.context
        )
        return [kw.get("text", "") for name, _, kw in layout.mock_calls if name.endswith("label")]

    assert not any("Own topology" in text for text in labels())  # Other Topology off
    settings.other_topology = True
    assert (
        "Own topology, bound from geometry. Landmarks: LandmarkBack, LandmarkFront, LandmarkLeft"
        in labels()
    )
    # The source's own vertices under other faces (its quads split into triangles) are a
    # target of its own topology too; the source's copy is not.
    rest, faces = tube(40, 24)
    quads = faces.indices.reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    split = scenes.mesh_object("Split", rest, np.full(len(triangles), 3), triangles.ravel())
    copy = scenes.mesh_object("Copy", rest, faces.sizes, faces.indices)
    settings.target = split
    assert any(text.startswith("Own topology") for text in labels())
    settings.target = copy
    assert not any("Own topology" in text for text in labels())


def test_the_binding_is_kept_with_the_target_and_found_again_only_when_its_inputs_change(
    api, extension, scenes, tubes
):
    name = extension.blender_data.kept_bindings.BINDING_PROPERTY
    source, target = tubes
    api.transfer_shape_key(source, "Bend", target, other_topology=True)
    first = scenes.key_positions(target, "Bend")
    digest = target[name]["digest"]
    assert len(target[name]["corners"]) == 3 * len(target.data.vertices)
    # Without the session's cached setup (a reopened file) it is read back: the same key.
    api.clear_cache()
    api.transfer_shape_key(source, "Bend", target, other_topology=True, replace=True)
    assert np.array_equal(scenes.key_positions(target, "Bend"), first)
    # It is what the transfer uses: a kept binding naming other points gives another key.
    weights = np.array(target[name]["weights"]).reshape(-1, 3)
    target[name]["weights"] = weights[:, ::-1].ravel().tolist()
    api.clear_cache()
    api.transfer_shape_key(source, "Bend", target, other_topology=True, replace=True)
    assert not np.array_equal(scenes.key_positions(target, "Bend"), first)
    # A kept binding that cannot be one (its corners off the source) is found again.
    corners = np.array(target[name]["corners"])
    target[name]["corners"] = (corners + len(source.data.vertices)).tolist()
    api.clear_cache()
    api.transfer_shape_key(source, "Bend", target, other_topology=True, replace=True)
    assert np.array_equal(scenes.key_positions(target, "Bend"), first)
    assert np.array_equal(np.array(target[name]["corners"]), corners)
    # One kept without the count of landmarks that held it (an older one) is found again too.
    assert target[name]["landmarks"] == 0
    del target[name]["landmarks"]
    target[name]["weights"] = weights[:, ::-1].ravel().tolist()
    api.clear_cache()
    api.transfer_shape_key(source, "Bend", target, other_topology=True, replace=True)
    assert np.array_equal(scenes.key_positions(target, "Bend"), first)
    assert target[name]["landmarks"] == 0
    # The target moved: its binding is found again and kept under another digest.
    target.location.x += 0.25
    scenes.bpy.context.view_layer.update()
    api.clear_cache()
    api.transfer_shape_key(source, "Bend", target, other_topology=True, replace=True)
    assert target[name]["digest"] != digest
    # Solved on a solve process (as batch.py solves), the worker's binding is kept too.
    del target[name]
    api.clear_cache()
    plan = api.plan_all_shape_keys(source, [target], other_topology=True, replace=True)
    api.write_shape_keys(plan.solve(workers=2, processes=True))
    assert len(target[name]["corners"]) == 3 * len(target.data.vertices)
    # The Ratio slider keeps a binding it had to find again.
    del target[name]
    api.clear_cache()
    api.set_ratio(target, "Bend", 0.5)
    assert len(target[name]["corners"]) == 3 * len(target.data.vertices)
    # A kept binding reaches the solve processes: the same keys as solved here.
    api.clear_cache()
    plan = api.plan_all_shape_keys(source, [target], other_topology=True, replace=True)
    there = plan.solve(workers=2, processes=True)
    api.clear_cache()
    here = plan.solve(workers=1)
    for a, b in zip(here, there, strict=True):
        assert np.array_equal(a.local_positions, b.local_positions)


def test_an_animation_onto_a_target_of_its_own_mesh_bends_frame_by_frame(api, scenes, tubes):
    source, target = tubes
    key = source.data.shape_keys.key_blocks["Bend"]
    for frame, value in ((1, 0.0), (3, 1.0)):
        key.value = value
        key.keyframe_insert("value", frame=frame)
    outcome = api.transfer_animation(
        source, target, (1, 3), as_shape_keys=True, other_topology=True
    )
    assert [k.name for k in outcome.keys] == [f"Limb frame {f}" for f in (1, 2, 3)]
    rest = scenes.positions(target)
    last = scenes.key_positions(target, "Limb frame 3")
    assert len(last) == len(target.data.vertices)
    reference = bend(rest, np.radians(70), 1.5, 2.5)  # the Bend key at its full value
    error = np.sqrt(np.mean(np.sum((last - reference) ** 2, axis=1)))
    motion = np.sqrt(np.mean(np.sum((reference - rest) ** 2, axis=1)))
    assert error / motion < 0.05
    assert np.abs(scenes.key_positions(target, "Limb frame 1") - rest).max() < 1e-5
    assert "stretch_transfer_binding" in target.keys()  # kept for the next transfer


def test_all_selected_meshes_with_other_topology_takes_meshes_of_their_own_too(scenes, tubes):
    bpy = scenes.bpy
    source, target = tubes
    settings = bpy.context.scene.stretch_transfer
    settings.source, settings.deformed_mode, settings.deformed_key = source, "SHAPE_KEY", "Bend"
    settings.to_selected = True
    scenes.select_only(target, source)
    with pytest.raises(RuntimeError, match="No selected mesh has"):
        bpy.ops.stretch_transfer.transfer()  # another vertex count: not a match without it
    assert target.data.shape_keys is None
    settings.other_topology = True
    assert bpy.ops.stretch_transfer.transfer() == {"FINISHED"}
    assert "Bend" in target.data.shape_keys.key_blocks
    scenes.select_only(source)
    with pytest.raises(RuntimeError, match="No mesh is selected besides the source"):
        bpy.ops.stretch_transfer.transfer()
