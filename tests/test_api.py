# SPDX-License-Identifier: GPL-3.0-or-later
"""api.transfer_shape_key: keys as the solver computes them, in world space, from each source.

Every expected shape is computed by calling the solver directly on positions read back from
Blender, so these tests check the adapter (frames, reading, writing), not the solver.
"""

from __future__ import annotations

import numpy as np
import pytest

from solver import Polygons, Transfer

pytestmark = pytest.mark.blender

ATOL = 2e-4  # keys are stored as float32; the solver stops at a relative residual of 1e-4


def reference_key(scenes, source, deformed_world, target, *, ratio=1.0, method="stretch", **kw):
    """The key the solver gives for these objects, in the target's local space."""
    source_rest = scenes.to_world(source, rest_local(scenes, source))
    target_rest = scenes.to_world(target, rest_local(scenes, target))
    transfer = Transfer(source_rest, target_rest, Polygons(*scenes.polygons(source)), **kw)
    result = transfer.solve(deformed_world, ratio=ratio, method=method)
    return scenes.to_local(target, result.positions)


def rest_local(scenes, ob):
    keys = ob.data.shape_keys
    if keys is None:
        return scenes.positions(ob)
    return scenes.key_positions(ob, keys.reference_key.name)


@pytest.fixture
def heads(scenes):
    """Suzanne with a 'Smile' key, and a re-sculpted Suzanne, placed differently in the world."""
    bpy = scenes.bpy
    source, target = scenes.head_pair()
    scenes.add_shape_key(source, "Smile", scenes.smooth_deformation(scenes.positions(source)))
    source.location = (3.0, -1.0, 0.5)
    source.rotation_euler = (0.0, 0.0, 0.7)
    target.location = (-2.0, 1.0, 0.0)
    target.rotation_euler = (0.4, -0.2, 1.1)
    target.scale = (1.5, 1.5, 1.5)
    bpy.context.view_layer.update()
    return source, target


def test_key_from_a_source_shape_key_matches_the_solver(scenes, api, heads):
    source, target = heads
    assert target.data.shape_keys is None
    outcome = api.transfer_shape_key(source, "Smile", target)

    keys = target.data.shape_keys
    assert [k.name for k in keys.key_blocks] == ["Basis", "Smile"]
    np.testing.assert_allclose(  # Basis made from the current mesh
        scenes.key_positions(target, "Basis"), scenes.positions(target), atol=1e-6
    )
    key = keys.key_blocks["Smile"]
    assert outcome.key == key and outcome.target == target
    assert key.relative_key == keys.reference_key
    assert key.value == pytest.approx(1.0)  # set explicitly (4.2 would start at 0)
    assert (key.slider_min, key.slider_max) == (0.0, 1.0)
    assert outcome.info.converged and outcome.info.relative_residual < 1e-4

    deformed = scenes.to_world(source, scenes.key_positions(source, "Smile"))
    expected = reference_key(scenes, source, deformed, target)
    written = scenes.key_positions(target, "Smile")
    assert np.abs(written - scenes.positions(target)).max() > 0.05  # it did move
    np.testing.assert_allclose(written, expected, atol=ATOL)


def test_world_transforms_are_honoured(scenes, api, heads):
    """Moving, turning or scaling the target object must not change the transferred shape."""
    source, target = heads
    moved = api.transfer_shape_key(source, "Smile", target).key
    placed = scenes.positions(target)
    shape_moved = scenes.key_positions(target, moved.name) - placed

    target.location, target.rotation_euler, target.scale = (0, 0, 0), (0, 0, 0), (1, 1, 1)
    scenes.bpy.context.view_layer.update()
    plain = api.transfer_shape_key(source, "Smile", target, name="Plain").key
    shape_plain = scenes.key_positions(target, plain.name) - placed
    np.testing.assert_allclose(shape_moved, shape_plain, atol=5e-3)

    # A local-space reading would not see the source's turn: the offset copy shows it does.
    offset = api.transfer_shape_key(source, "Smile", target, method="offset", name="Offset").key
    source_offsets = scenes.to_world(source, scenes.key_positions(source, "Smile")) - (
        scenes.to_world(source, rest_local(scenes, source))
    )
    written_world = scenes.to_world(target, scenes.key_positions(target, offset.name))
    np.testing.assert_allclose(
        written_world - scenes.to_world(target, placed), source_offsets, atol=1e-5
    )


def test_a_negative_scale_target_gets_the_key_its_unmirrored_mesh_gets(scenes, api, heads):
    """A negative-scale object is a mirror image of the source in the world (inside out under
    the shared faces). Its key, in its own local space, is the one the same mesh gets at positive
    scale, so Blender shows it mirrored, as the object is."""
    source, target = heads
    plain = api.transfer_shape_key(source, "Smile", target, name="Plain")
    target.scale = (-1.5, 1.5, 1.5)
    scenes.bpy.context.view_layer.update()
    mirrored = api.transfer_shape_key(source, "Smile", target, name="Mirrored")
    assert mirrored.info.mirrored and not plain.info.mirrored
    assert mirrored.info.inverted_triangles == 0
    assert any("mirror image" in w for w in mirrored.warnings)  # the panel reports it
    np.testing.assert_allclose(
        scenes.key_positions(target, "Mirrored"), scenes.key_positions(target, "Plain"), atol=5e-3
    )


def test_key_from_another_object_matches_the_solver(scenes, api, heads):
    source, target = heads
    sculpted = scenes.copy_object(source, "HeadSculpt")
    scenes.set_positions(sculpted, scenes.smooth_deformation(scenes.positions(source), 0.2))
    sculpted.rotation_euler = source.rotation_euler  # in place over the source
    scenes.bpy.context.view_layer.update()

    outcome = api.transfer_shape_key(source, sculpted, target)
    assert outcome.key.name == "HeadSculpt"  # named after the object
    assert outcome.warnings == []
    deformed = scenes.to_world(sculpted, scenes.positions(sculpted))
    expected = reference_key(scenes, source, deformed, target)
    np.testing.assert_allclose(scenes.key_positions(target, "HeadSculpt"), expected, atol=ATOL)


def test_a_deformed_object_placed_beside_the_source_is_flagged(scenes, api, heads):
    source, target = heads
    beside = scenes.copy_object(source, "Beside")
    beside.location = (source.location.x + 10.0, 0.0, 0.0)
    scenes.bpy.context.view_layer.update()
    outcome = api.transfer_shape_key(source, beside, target, method="offset")
    assert any("stands apart" in w for w in outcome.warnings)


def test_evaluated_source_uses_the_armature_pose(scenes, api):
    source, _ = scenes.armature_cylinder()
    target = scenes.copy_object(source, "Thick")
    target.modifiers.clear()
    scenes.set_positions(target, scenes.resculpt(scenes.positions(source), 0.2))
    scenes.bpy.context.scene.frame_set(7)

    outcome = api.transfer_shape_key(source, None, target)
    assert outcome.key.name == "Cylinder frame 7"
    deformed = scenes.to_world(source, scenes.evaluated_positions(source))
    assert np.abs(deformed - scenes.positions(source)).max() > 0.5  # the pose bends it
    expected = reference_key(scenes, source, deformed, target)
    np.testing.assert_allclose(scenes.key_positions(target, outcome.key.name), expected, atol=ATOL)
    record = target.stretch_transfer_keys[outcome.key.name]
    assert record.deformed_mode == "EVALUATED" and record.frame == 7


def test_methods_quality_and_springs_reach_the_solver(scenes, api, heads):
    source, target = heads
    deformed = scenes.to_world(source, scenes.key_positions(source, "Smile"))
    for method, options in (
        ("deformation_gradient", {}),
        ("stretch", {"bending": False, "internal": False}),
    ):
        name = f"{method}-{len(options)}"
        api.transfer_shape_key(source, "Smile", target, name=name, method=method, **options)
        expected = reference_key(scenes, source, deformed, target, method=method, **options)
        np.testing.assert_allclose(scenes.key_positions(target, name), expected, atol=ATOL)
    precise = api.transfer_shape_key(source, "Smile", target, name="precise", quality="precise")
    assert precise.info.relative_residual < 1e-5


def test_ratio_above_one_opens_the_slider_to_two(scenes, api, heads):
    source, target = heads
    half = api.transfer_shape_key(source, "Smile", target, name="Half", ratio=0.5).key
    more = api.transfer_shape_key(source, "Smile", target, name="More", ratio=1.5).key
    assert half.slider_max == 1.0 and more.slider_max == 2.0
    rest = scenes.positions(target)
    full = api.transfer_shape_key(source, "Smile", target).key
    reach = {
        k.name: np.abs(scenes.key_positions(target, k.name) - rest).max()
        for k in (half, full, more)
    }
    assert reach["Half"] < reach["Smile"] < reach["More"]


def test_taken_names_get_a_suffix_and_replace_overwrites_in_place(scenes, api, heads):
    source, target = heads
    api.transfer_shape_key(source, "Smile", target)
    second = api.transfer_shape_key(source, "Smile", target, ratio=0.5)
    assert second.key.name == "Smile.001"

    key = target.data.shape_keys.key_blocks["Smile"]
    key.value = 0.3
    key.slider_max = 1.5
    driver = target.data.shape_keys.driver_add('key_blocks["Smile"].mute')
    before = scenes.key_positions(target, "Smile")
    replaced = api.transfer_shape_key(source, "Smile", target, replace=True, ratio=0.5)
    names = [k.name for k in target.data.shape_keys.key_blocks]
    assert names == ["Basis", "Smile", "Smile.001"]  # same place, nothing added
    assert replaced.key.value == pytest.approx(0.3)  # a replaced key keeps its value...
    assert replaced.key.slider_max == pytest.approx(1.5)  # ...and its wider range
    assert target.data.shape_keys.animation_data.drivers[0] == driver  # ...and its drivers
    after = scenes.key_positions(target, "Smile")
    assert np.abs(after - before).max() > 0.01
    np.testing.assert_allclose(after, scenes.key_positions(target, "Smile.001"), atol=1e-6)


def test_pin_group_holds_vertices_and_mask_group_limits_the_key(scenes, api, heads):
    source, target = heads
    held = np.flatnonzero(scenes.positions(target)[:, 0] > 0.3)
    group = target.vertex_groups.new(name="hold")
    group.add(held.tolist(), 1.0, "REPLACE")
    target.vertex_groups.new(name="face")
    outcome = api.transfer_shape_key(source, "Smile", target, pin_group="hold", mask_group="face")
    written = scenes.key_positions(target, "Smile")
    np.testing.assert_allclose(written[held], scenes.positions(target)[held], atol=1e-6)
    free = np.setdiff1d(np.arange(len(written)), held)
    assert np.abs(written[free] - scenes.positions(target)[free]).max() > 0.05
    assert outcome.key.vertex_group == "face"
    assert outcome.info.pinned_vertices == len(held)


def test_keep_static_keeps_unmoved_vertices_exact(scenes, api, heads):
    source, target = heads
    smile = scenes.key_positions(source, "Smile")
    still = np.abs(smile - rest_local(scenes, source)).max(axis=1) < 1e-7
    assert still.sum() > 50
    api.transfer_shape_key(source, "Smile", target, keep_static=True)
    written = scenes.key_positions(target, "Smile")
    np.testing.assert_array_equal(
        written[still], scenes.positions(target)[still].astype(np.float32)
    )


def test_solver_setup_is_cached_per_pair_and_renewed_when_a_mesh_changes(
    scenes, api, extension, heads, monkeypatch
):
    source, target = heads
    bridge = extension.blender_data.solver_bridge
    api.clear_cache()
    misses, hits = bridge.statistics.misses, bridge.statistics.hits
    api.transfer_shape_key(source, "Smile", target)
    api.transfer_shape_key(source, "Smile", target, ratio=0.5)
    assert (bridge.statistics.misses, bridge.statistics.hits) == (misses + 1, hits + 1)

    target.data.shape_keys.reference_key.data[0].co.x += 0.1  # the target's rest changed
    api.transfer_shape_key(source, "Smile", target, ratio=0.5)
    assert bridge.statistics.misses == misses + 2  # a stale setup is never used

    monkeypatch.setattr(bridge, "CACHE_VERTICES", 600)  # room for one Suzanne pair only
    other = scenes.copy_object(target, "Third")
    scenes.set_positions(other, scenes.resculpt(scenes.positions(other), 0.05))
    api.transfer_shape_key(source, "Smile", other)
    assert bridge.cached_pairs() == 1


def test_quality_is_a_per_solve_setting_that_reuses_the_pairs_setup(scenes, api, extension, heads):
    source, target = heads
    bridge, presets = extension.blender_data.solver_bridge, extension.blender_data.options
    api.clear_cache()
    api.transfer_shape_key(source, "Smile", target)
    misses, hits = bridge.statistics.misses, bridge.statistics.hits
    for quality in ("fast", "precise", "balanced"):
        outcome = api.transfer_shape_key(source, "Smile", target, quality=quality, replace=True)
        preset = presets.QUALITY_PRESETS[quality]
        assert outcome.info.tolerance == preset.tolerance
        assert outcome.info.max_iterations == preset.max_iterations
        assert outcome.info.relative_residual <= preset.tolerance
    # Springs and factorisations were built once: the three changes found them in the cache.
    assert (bridge.statistics.misses, bridge.statistics.hits) == (misses, hits + 3)


@pytest.mark.parametrize("name", ["k" * 70, "Lächeln" * 10], ids=["ascii", "utf-8"])
def test_replace_replaces_a_key_named_beyond_blenders_limit(scenes, api, heads, name):
    # Blender keeps 63 bytes of a key's name (cut where a character ends): the comparison
    # that finds the key to replace must use the same name.
    source, target = heads
    first = api.transfer_shape_key(source, "Smile", target, name=name, replace=True)
    kept = first.key.name
    assert len(kept.encode()) <= 63 and name.startswith(kept)
    again = api.transfer_shape_key(source, "Smile", target, name=name, replace=True, ratio=0.5)
    assert target.data.shape_keys.key_blocks.keys() == ["Basis", kept]
    assert again.key == first.key and [r.name for r in target.stretch_transfer_keys] == [kept]
