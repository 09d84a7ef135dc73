# SPDX-License-Identifier: GPL-3.0-or-later
"""Bad input gets a StretchTransferError naming the problem, and nothing is written."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def state(ob) -> tuple:
    """Everything a failed transfer must leave as it was on ``ob``."""
    keys = ob.data.shape_keys
    blocks = [] if keys is None else list(keys.key_blocks)
    data = [np.array([p.co[:] for p in k.points]).tobytes() for k in blocks]
    return (
        [k.name for k in blocks],
        data,
        [(k.value, k.slider_max, k.vertex_group) for k in blocks],
        len(ob.stretch_transfer_keys),
        np.array([v.co[:] for v in ob.data.vertices]).tobytes(),
    )


@pytest.fixture
def heads(scenes):
    source, target = scenes.head_pair()
    scenes.add_shape_key(source, "Smile", scenes.smooth_deformation(scenes.positions(source)))
    return source, target


def mesh_from(scenes, name, vertices, faces):
    mesh = scenes.bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in vertices], [], faces)
    return scenes.link(scenes.bpy.data.objects.new(name, mesh))


def expect_error(api, target, match, call, category):
    """``call`` raises the error ``category`` (a class name in ``api``) and changes nothing."""
    before = state(target)
    with pytest.raises(getattr(api, category), match="(?i)" + match):
        call()
    assert state(target) == before


def test_vertex_counts_differ(scenes, api, heads):
    source, _ = heads
    cube = scenes.subdivided_cube()
    expect_error(
        api,
        cube,
        "source and target have 507 and 152 vertices",
        lambda: api.transfer_shape_key(source, "Smile", cube),
        "MismatchError",
    )


def test_same_count_other_connectivity(scenes, api, heads):
    source, _ = heads
    faces = [list(p.vertices) for p in source.data.polygons]
    order = np.roll(np.arange(len(source.data.vertices)), 7)  # same faces, other vertices
    other = mesh_from(
        scenes, "Scrambled", scenes.positions(source), [order[f].tolist() for f in faces]
    )
    expect_error(
        api,
        other,
        "as many vertices as the source but other connectivity",
        lambda: api.transfer_shape_key(source, "Smile", other),
        "MismatchError",
    )


def test_reordered_polygons_count_as_the_same_mesh(scenes, api, heads):
    source, _ = heads
    faces = [list(p.vertices) for p in source.data.polygons][::-1]  # an export round trip
    reordered = mesh_from(scenes, "Reordered", scenes.resculpt(scenes.positions(source)), faces)
    outcome = api.transfer_shape_key(source, "Smile", reordered)
    assert outcome.info.converged


def test_no_faces(scenes, api, heads):
    source, _ = heads
    cloud = mesh_from(scenes, "Cloud", scenes.positions(source), [])
    expect_error(
        api,
        cloud,
        "'Cloud' has no faces",
        lambda: api.transfer_shape_key(source, "Smile", cloud),
        "MismatchError",
    )


def test_non_mesh_objects(scenes, api, heads):
    bpy = scenes.bpy
    source, target = heads
    empty = scenes.link(bpy.data.objects.new("Empty", None))
    curve = scenes.link(bpy.data.objects.new("Curve", bpy.data.curves.new("Curve", "CURVE")))
    expect_error(
        api,
        target,
        "the target 'Empty' is not a mesh \\(its type is Empty\\)",
        lambda: api.transfer_shape_key(source, "Smile", empty),
        "MismatchError",
    )
    expect_error(
        api,
        target,
        "source 'Curve' is not a mesh \\(its type is Curve\\)",
        lambda: api.transfer_shape_key(curve, "Smile", target),
        "MismatchError",
    )
    expect_error(
        api,
        target,
        "deformed source 'Curve' is not a mesh",
        lambda: api.transfer_shape_key(source, curve, target),
        "MismatchError",
    )
    expect_error(
        api,
        target,
        "must be a mesh object, got str",
        lambda: api.transfer_shape_key(source, "Smile", "NewHead"),
        "MismatchError",
    )
    expect_error(
        api,
        target,
        "deformed: expected a mesh object, the name of one of the source's",
        lambda: api.transfer_shape_key(source, 3, target),
        "BadOptionError",
    )


def test_the_target_is_the_source(scenes, api, heads):
    source, _ = heads
    expect_error(
        api,
        source,
        "same object 'Head'",
        lambda: api.transfer_shape_key(source, "Smile", source),
        "UnsafeTargetError",
    )


def test_missing_key_group_and_bad_options(scenes, api, heads):
    source, target = heads
    missing, bad = "MissingInputError", "BadOptionError"
    cases = [
        ("has no shape key 'Frown'", dict(deformed="Frown"), missing),
        ("no vertex group 'jaw' \\(given as pin group\\)", dict(pin_group="jaw"), missing),
        ("no vertex group 'lips' \\(given as mask group\\)", dict(mask_group="lips"), missing),
        ("ratio: expected a number in \\[-10, 10\\], got 11.0", dict(ratio=11), bad),
        ("ratio: expected a number in", dict(ratio=float("nan")), bad),
        (
            "method: expected one of stretch, deformation_gradient, offset",
            dict(method="affine"),
            bad,
        ),
        ("quality: expected one of fast, balanced, precise", dict(quality="best"), bad),
        ("the shape key name is empty", dict(name=""), bad),
    ]
    for match, kwargs, category in cases:
        deformed = kwargs.pop("deformed", "Smile")
        expect_error(
            api,
            target,
            match,
            lambda d=deformed, k=kwargs: api.transfer_shape_key(source, d, target, **k),
            category,
        )


def test_the_basis_cannot_be_replaced(scenes, api, heads):
    source, target = heads
    api.transfer_shape_key(source, "Smile", target)
    expect_error(
        api,
        target,
        "'Basis' is the basis key of 'NewHead'",
        lambda: api.transfer_shape_key(source, "Smile", target, name="Basis", replace=True),
        "BadOptionError",
    )


def test_in_background_a_file_saved_in_edit_mode_is_transferred_as_saved(
    scenes, api, heads, tmp_path
):
    # A file saved in Edit Mode opens with its objects in Edit Mode, and a headless script (or
    # batch.py) has no way to leave it: the mesh as saved is taken, out of Edit Mode.
    bpy = scenes.bpy
    assert bpy.app.background
    source, target = heads
    expected = api.compute_shape_key(source, "Smile", target).local_positions
    scenes.select_only(source, target, active=target)
    bpy.ops.object.mode_set(mode="EDIT")
    path = tmp_path / "editing.blend"
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    source, target = bpy.data.objects["Head"], bpy.data.objects["NewHead"]
    assert source.mode == target.mode == "EDIT"
    outcome = api.transfer_shape_key(source, "Smile", target)
    assert target.mode == "OBJECT"
    np.testing.assert_allclose(scenes.key_positions(target, outcome.key.name), expected, atol=1e-6)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy.ops.wm.open_mainfile(filepath=str(path))  # and the key is in the saved file
    np.testing.assert_allclose(
        scenes.key_positions(bpy.data.objects["NewHead"], "Smile"), expected, atol=1e-6
    )


def test_deformed_object_and_evaluated_source_must_keep_the_vertex_count(scenes, api, heads):
    source, target = heads
    smooth = scenes.copy_object(source, "Smooth")
    smooth.modifiers.new("Subdivision", "SUBSURF")
    expect_error(
        api,
        target,
        "deformed source 'Smooth' has .* vertices after its modifiers",
        lambda: api.transfer_shape_key(source, smooth, target),
        "MismatchError",
    )
    source.modifiers.new("Subdivision", "SUBSURF")
    expect_error(
        api,
        target,
        "vertices as evaluated and 507 in its mesh",
        lambda: api.transfer_shape_key(source, None, target),
        "MismatchError",
    )
    cube = scenes.subdivided_cube()
    expect_error(
        api,
        target,
        "source and deformed source have 507 and 152 vertices",
        lambda: api.transfer_shape_key(source, cube, target),
        "MismatchError",
    )


def test_solver_value_errors_become_the_projects_error(scenes, api, heads):
    source, target = heads
    target.data.vertices[5].co = (float("nan"), 0.0, 0.0)
    expect_error(
        api,
        target,
        "Cannot set up the transfer from 'Head' onto 'NewHead': target_rest: 1 vertices have NaN",
        lambda: api.transfer_shape_key(source, "Smile", target),
        "BadOptionError",
    )


def test_a_solve_that_does_not_converge_writes_nothing(scenes, api, extension, monkeypatch):
    options = extension.blender_data.options
    monkeypatch.setitem(options.QUALITY_PRESETS, "fast", options.QualityPreset("Fast", 1e-9, 1))
    source, target = scenes.rippled_pair()  # the springs solve part of it
    before = state(target)
    with pytest.raises(
        api.NotConvergedError, match="did not converge: a vertex would still move"
    ) as caught:
        api.transfer_shape_key(source, "Stretch", target, quality="fast")
    assert state(target) == before
    assert not caught.value.info.converged and caught.value.info.remaining_move > 1e-9
    assert (caught.value.target_name, caught.value.key_name) == ("RippledTube", "Stretch")

    outcome = api.transfer_shape_key(
        source, "Stretch", target, quality="fast", accept_unconverged=True
    )
    assert not outcome.info.converged and any("still to move" in w for w in outcome.warnings)


def test_transfer_all_needs_keys_that_match(scenes, api, heads):
    source, target = heads
    bare = scenes.suzanne("Bare")
    expect_error(
        api,
        target,
        "'Bare' has no shape keys to transfer",
        lambda: api.transfer_all_shape_keys(bare, target),
        "MissingInputError",
    )
    expect_error(
        api,
        target,
        "No shape key of 'Head' matches the pattern 'brow\\*'",
        lambda: api.transfer_all_shape_keys(source, target, key_filter="brow*"),
        "MissingInputError",
    )
    expect_error(
        api,
        target,
        "has no shape key 'Frown'",
        lambda: api.transfer_all_shape_keys(source, target, key_filter=["Smile", "Frown"]),
        "MissingInputError",
    )


def test_set_ratio_needs_a_transferred_key(scenes, api, heads):
    _, target = heads
    scenes.add_shape_key(target, "Sculpted", scenes.positions(target))
    expect_error(
        api,
        target,
        "'Sculpted' on 'NewHead' was not made by Stretch Transfer",
        lambda: api.set_ratio(target, "Sculpted", 0.5),
        "MissingInputError",
    )
    expect_error(
        api,
        target,
        "has no shape key 'Nope'",
        lambda: api.set_ratio(target, "Nope", 1),
        "MissingInputError",
    )


def test_a_target_scaled_to_zero_is_refused(scenes, api, heads):
    source, target = heads
    target.scale = (1.0, 0.0, 1.0)
    scenes.bpy.context.view_layer.update()
    expect_error(
        api,
        target,
        "the target 'NewHead' is scaled to zero along an axis",
        lambda: api.transfer_shape_key(source, "Smile", target),
        "MismatchError",
    )


def test_check_targets_refuses_a_bad_target_among_good_ones_without_solving(
    scenes, api, extension, heads
):
    source, target = heads
    cube = scenes.subdivided_cube()
    bridge = extension.blender_data.solver_bridge
    lookups = bridge.statistics.hits + bridge.statistics.misses
    api.check_targets(source, [target], pin_group=None)
    with pytest.raises(api.MismatchError, match="Source and target have 507 and 152 vertices"):
        api.check_targets(source, [target, cube])
    with pytest.raises(api.MissingInputError, match="no vertex group 'jaw'"):
        api.check_targets(source, [target], pin_group="jaw")
    with pytest.raises(api.BadOptionError, match="frames: Blender's frames end at"):
        api.check_frames((1, 2_000_000))
    assert api.check_frames((3, 5)) == range(3, 6)
    assert bridge.statistics.hits + bridge.statistics.misses == lookups  # nothing was set up


def subdivide(scenes, ob) -> None:
    """More vertices on ``ob``'s mesh, as an artist's edit makes them."""
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:8], cuts=1)
    bm.to_mesh(ob.data)
    bm.free()
    ob.data.update()


@pytest.mark.parametrize("edit", ["more vertices", "moved vertex", "edit mode", "removed"])
def test_a_target_changed_between_solve_and_write_is_refused_and_kept(scenes, api, heads, edit):
    bpy = scenes.bpy
    source, target = heads
    scenes.add_shape_key(target, "Mine", scenes.positions(target) + 0.01)  # the artist's own
    pending = api.compute_shape_key(source, "Smile", target)
    if edit == "more vertices":
        subdivide(scenes, target)
    elif edit == "moved vertex":
        target.data.shape_keys.reference_key.points[0].co.x += 0.2
    elif edit == "edit mode":
        scenes.select_only(target)
        bpy.ops.object.mode_set(mode="EDIT")
    before = state(target) if edit != "removed" else None
    if edit == "removed":
        bpy.data.objects.remove(target)
    message = {"removed": "is gone", "edit mode": "'NewHead' is in Edit Mode"}.get(
        edit, "'NewHead' changed after key 'Smile' was solved"
    )
    try:
        with pytest.raises(api.StretchTransferError, match=message):
            api.write_shape_keys([pending])
        if before is not None:
            assert state(target) == before  # no half-written key, nothing of the artist's lost
    finally:
        if edit == "edit mode":
            bpy.ops.object.mode_set(mode="OBJECT")


def test_the_slider_worker_keeps_a_key_whose_target_was_edited_meanwhile(
    scenes, api, extension, heads
):
    source, target = heads
    api.transfer_shape_key(source, "Smile", target)
    worker = extension.blender_data.ratio_slider_worker
    record = target.stretch_transfer_keys["Smile"]
    with extension.blender_data.key_records.quiet_ratio_updates():
        record.ratio = 0.5
    worker.request(target, "Smile")
    worker.tick()  # the solve runs in its thread while the artist edits the target
    subdivide(scenes, target)
    before = state(target)
    worker.run_until_idle()
    assert "'NewHead' changed after key 'Smile' was solved" in record.status
    assert state(target) == before
