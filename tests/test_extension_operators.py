# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's operators, run through bpy.ops on scenes built in the test."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture
def heads(scenes):
    """Source head with 'Smile' and 'Frown', the target head active and selected."""
    source, target = scenes.smiling_head_pair()
    scenes.select_only(target)
    settings = scenes.bpy.context.scene.stretch_transfer
    settings.source = source
    settings.deformed_mode = "SHAPE_KEY"
    settings.deformed_key = "Smile"
    return source, target, settings


def key_names(ob) -> list[str]:
    keys = ob.data.shape_keys
    return [] if keys is None else keys.key_blocks.keys()


def test_transfer_writes_what_the_api_computes(scenes, api, heads):
    bpy = scenes.bpy
    source, target, settings = heads
    settings.ratio = 0.7
    expected = api.compute_shape_key(source, "Smile", target, ratio=0.7).local_positions
    assert bpy.ops.stretch_transfer.transfer() == {"FINISHED"}
    assert key_names(target) == ["Basis", "Smile"]  # the active object is the target
    key = target.data.shape_keys.key_blocks["Smile"]
    assert key.value == pytest.approx(1.0)
    assert (key.slider_min, key.slider_max) == (0.0, 1.0)
    np.testing.assert_allclose(scenes.key_positions(target, "Smile"), expected, atol=1e-6)
    record = target.stretch_transfer_keys["Smile"]
    assert record.source == source and record.ratio == pytest.approx(0.7)


def test_transfer_from_an_object_onto_an_explicit_target(scenes, heads):
    bpy = scenes.bpy
    source, target, settings = heads
    sculpt = scenes.copy_object(source, "Sculpt")
    scenes.set_positions(sculpt, scenes.smooth_deformation(scenes.positions(source), 0.2))
    scenes.select_only(source)  # the active object is not the target now
    settings.deformed_mode = "OBJECT"
    settings.deformed_object = sculpt
    settings.target = target
    settings.key_name = "Sculpted"
    settings.mask_group = ""
    assert bpy.ops.stretch_transfer.transfer() == {"FINISHED"}
    assert key_names(target) == ["Basis", "Sculpted"]
    assert key_names(source) == ["Basis", "Smile", "Frown"]


def test_transfer_of_the_evaluated_source(scenes, api):
    bpy = scenes.bpy
    cylinder, _ = scenes.armature_cylinder()
    target = scenes.copy_object(cylinder, "Thick")
    target.modifiers.clear()
    scenes.set_positions(target, scenes.resculpt(scenes.positions(cylinder), 0.2))
    scenes.select_only(target)
    settings = bpy.context.scene.stretch_transfer
    settings.source = cylinder
    settings.deformed_mode = "EVALUATED"
    assert bpy.ops.stretch_transfer.transfer() == {"FINISHED"}
    name = f"Cylinder frame {bpy.context.scene.frame_current}"
    written = scenes.key_positions(target, name)
    expected = api.compute_shape_key(cylinder, None, target).local_positions
    np.testing.assert_allclose(written, expected, atol=1e-6)
    assert np.abs(written - scenes.positions(target)).max() > 0.5  # bent like the pose


def test_transfer_all_onto_every_selected_matching_mesh(scenes, heads):
    bpy = scenes.bpy
    source, target, settings = heads
    second = scenes.copy_object(target, "OtherHead")
    scenes.set_positions(second, scenes.resculpt(scenes.positions(source), -0.1))
    cube = scenes.subdivided_cube()
    scenes.select_only(target, second, cube, source)
    settings.to_selected = True
    assert bpy.ops.stretch_transfer.transfer_all() == {"FINISHED"}
    assert key_names(target) == ["Basis", "Smile", "Frown"]
    assert key_names(second) == ["Basis", "Smile", "Frown"]
    assert key_names(cube) == []  # another vertex count: not a match, left alone
    assert key_names(source) == ["Basis", "Smile", "Frown"]
    settings.key_filter = "fr*"
    assert bpy.ops.stretch_transfer.transfer_all() == {"FINISHED"}
    assert key_names(second) == ["Basis", "Smile", "Frown", "Frown.001"]


def test_one_bad_selected_target_stops_the_run_before_anything_is_written(scenes, heads):
    bpy = scenes.bpy
    source, target, settings = heads
    faces = [list(p.vertices) for p in source.data.polygons]
    order = np.roll(np.arange(len(source.data.vertices)), 3)
    mesh = bpy.data.meshes.new("Scrambled")
    mesh.from_pydata(scenes.positions(source).tolist(), [], [order[f].tolist() for f in faces])
    scrambled = scenes.link(bpy.data.objects.new("Scrambled", mesh))
    scenes.select_only(target, scrambled)
    settings.to_selected = True
    with pytest.raises(RuntimeError, match="'Scrambled' has as many vertices as the source but"):
        bpy.ops.stretch_transfer.transfer()
    assert key_names(target) == [] and key_names(scrambled) == []


@pytest.mark.parametrize(
    ("arrange", "message"),
    [
        (lambda s, sc, src, tgt: setattr(s, "source", None), "Pick a source"),
        (lambda s, sc, src, tgt: setattr(s, "deformed_key", ""), "Pick a shape key of the source"),
        (
            lambda s, sc, src, tgt: setattr(s, "deformed_key", "Basis"),
            "'Basis' is the source's basis",
        ),
        (
            lambda s, sc, src, tgt: setattr(s, "deformed_mode", "OBJECT"),
            "Pick a deformed source",
        ),
        (
            lambda s, sc, src, tgt: setattr(s, "target", sc.subdivided_cube()),
            "Source and target have 507 and 152 vertices",
        ),
        (
            lambda s, sc, src, tgt: setattr(
                s, "target", sc.link(sc.bpy.data.objects.new("Lamp", None))
            ),
            "The target 'Lamp' is not a mesh",
        ),
        (
            lambda s, sc, src, tgt: sc.select_only(src),
            "Pick a target \\(or make a mesh the active object\\)",
        ),
        (
            lambda s, sc, src, tgt: setattr(s, "to_selected", True) or sc.select_only(src),
            "No selected mesh has 507 vertices like the source",
        ),
    ],
)
def test_poll_says_why_transfer_cannot_run(scenes, heads, arrange, message):
    bpy = scenes.bpy
    source, target, settings = heads
    arrange(settings, scenes, source, target)
    assert not bpy.ops.stretch_transfer.transfer.poll()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.stretch_transfer.transfer()
    assert key_names(target) == []


def test_poll_of_transfer_all_wants_source_keys(scenes, heads):
    bpy = scenes.bpy
    *_, settings = heads
    settings.source = scenes.suzanne("Plain")
    with pytest.raises(RuntimeError, match="The source 'Plain' has no shape keys to transfer"):
        bpy.ops.stretch_transfer.transfer_all()


def test_errors_are_reported_and_nothing_is_written(scenes, heads):
    bpy = scenes.bpy
    source, target, settings = heads
    settings.pin_group = "jaw"
    with pytest.raises(RuntimeError, match="Error: The target 'NewHead' has no vertex group 'jaw'"):
        bpy.ops.stretch_transfer.transfer()
    assert key_names(target) == []
    settings.pin_group = ""
    mesh = bpy.data.meshes.new("Points")
    mesh.from_pydata(scenes.positions(source).tolist(), [], [])
    settings.target = scenes.link(bpy.data.objects.new("Points", mesh))
    with pytest.raises(RuntimeError, match="The target 'Points' has no faces"):
        bpy.ops.stretch_transfer.transfer()


def test_a_solve_that_does_not_converge_is_a_warning_and_writes_nothing(
    scenes, extension, monkeypatch
):
    bpy = scenes.bpy
    source, target = scenes.rippled_pair()  # the springs solve part of it
    scenes.select_only(target)
    settings = bpy.context.scene.stretch_transfer
    settings.source = source
    settings.deformed_mode = "SHAPE_KEY"
    settings.deformed_key = "Stretch"
    options = extension.blender_data.options
    monkeypatch.setitem(options.QUALITY_PRESETS, "fast", options.QualityPreset("Fast", 1e-9, 1))
    settings.quality = "fast"
    assert bpy.ops.stretch_transfer.transfer() == {"CANCELLED"}
    assert key_names(target) == []
    settings.accept_unconverged = True
    assert bpy.ops.stretch_transfer.transfer() == {"FINISHED"}
    assert key_names(target) == ["Basis", "Stretch"]
