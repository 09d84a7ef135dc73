# SPDX-License-Identifier: GPL-3.0-or-later
"""batch.py in a subprocess with the bpy module, on .blend files built and saved here.

What each run wrote is read back in this process: the keys equal what ``api`` computes for the
same input (one code path), caches play back through their modifiers from the output's folder,
and the report holds every key's and frame's figures.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from test_target_safety import linked_head

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[1]
BATCH = ROOT / "batch.py"
FRAMES = (1, 6)


# -- the scene ----------------------------------------------------------------------------------


def build_scene(bpy, scenes) -> None:
    """Heads with keys, two targets, an armature-animated arm and its target, misfits."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    base, hero = scenes.head_pair("Base", "Hero")
    rest = scenes.positions(base)
    scenes.add_shape_key(base, "Smile", scenes.smooth_deformation(rest))
    scenes.add_shape_key(base, "Puff", scenes.smooth_deformation(rest, 0.15) * 1.02)
    hero2 = scenes.copy_object(base, "Hero2")
    scenes.set_positions(hero2, scenes.resculpt(rest, -0.1))
    sculpted = scenes.copy_object(base, "Sculpted")
    scenes.set_positions(sculpted, scenes.smooth_deformation(rest, 0.2))
    target_rest = scenes.positions(hero)
    back = [i for i, p in enumerate(target_rest) if p[1] > 0.3]
    hero.vertex_groups.new(name="pins").add(back, 1.0, "REPLACE")
    hero.vertex_groups.new(name="mask").add(
        [i for i, p in enumerate(target_rest) if p[0] > 0.0], 1.0, "REPLACE"
    )

    arm, rig = scenes.armature_cylinder("Arm")
    bone = rig.pose.bones["upper"]
    for frame, angle in ((FRAMES[0], 0.0), (FRAMES[1], 60.0)):
        bone.rotation_euler = (np.radians(angle), 0.0, 0.0)
        bone.keyframe_insert("rotation_euler", frame=frame)
    for name, amount in (("ArmHero", 0.2), ("ArmHero.L", 0.1), ("ArmHero_L", -0.1)):
        arm_hero = scenes.copy_object(arm, name)
        arm_hero.modifiers.clear()
        arm_hero.vertex_groups.clear()
        scenes.set_positions(arm_hero, scenes.resculpt(scenes.positions(arm), amount))
    broken = scenes.copy_object(arm, "ArmBroken")  # gains vertices from frame 4 on
    broken.modifiers.new("Armature", "ARMATURE").object = rig
    subdivision = broken.modifiers.new("Subdivision", "SUBSURF")
    subdivision.show_viewport = False
    subdivision.keyframe_insert("show_viewport", frame=3)
    subdivision.show_viewport = True
    subdivision.keyframe_insert("show_viewport", frame=4)
    scenes.subdivided_cube("Cube")
    twin = scenes.link(base.copy())  # Alt+D: the source's own mesh
    twin.name = "BaseTwin"
    broken_hero = scenes.copy_object(hero, "HeroNaN")  # coordinates the solver refuses
    broken_hero.data.vertices[5].co = (float("nan"), 0.0, 0.0)
    hero_twin = scenes.link(hero.copy())  # Alt+D of a target
    hero_twin.name = "HeroTwin"
    hero_twin.location.x += 3.0
    import bmesh

    remeshed = scenes.copy_object(hero, "HeroRemeshed")  # Hero's surface, its own topology
    remeshed.vertex_groups.clear()
    mesh = bmesh.new()
    mesh.from_mesh(remeshed.data)
    bmesh.ops.subdivide_edges(mesh, edges=mesh.edges[:], cuts=1, use_grid_fill=True)
    mesh.to_mesh(remeshed.data)
    mesh.free()
    bpy.context.scene.frame_set(1)


@pytest.fixture(scope="module")
def scene_file(bpy_module, tmp_path_factory) -> Path:
    import blender_scenes

    folder = tmp_path_factory.mktemp("input")
    build_scene(bpy_module, blender_scenes)
    linked_head(blender_scenes, folder)  # LibHead, linked from folder/library.blend
    path = folder / "scene.blend"
    bpy_module.context.preferences.filepaths.save_version = 0
    bpy_module.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    bpy_module.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return path


# -- running and reading --------------------------------------------------------------------------


def run_batch(
    *arguments, cwd: Path | None = None, tmpdir: Path | None = None
) -> subprocess.CompletedProcess:
    """``python batch.py ARGUMENTS`` with the bpy module, in a fresh user folder (and with
    ``tmpdir`` as the system's temporary folder, when given)."""
    with tempfile.TemporaryDirectory(prefix="st-batch-user-") as user:
        env = {**os.environ, "BLENDER_USER_RESOURCES": user}
        if tmpdir is not None:
            env["TMPDIR"] = str(tmpdir)
        return subprocess.run(
            [sys.executable, str(BATCH), *map(str, arguments)],
            capture_output=True,
            text=True,
            timeout=600,
            env=env,
            cwd=cwd,
        )


def error_lines(result: subprocess.CompletedProcess) -> list[str]:
    return [line for line in result.stderr.splitlines() if "error:" in line]


def succeeded(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stdout + result.stderr
    assert not error_lines(result)
    return result


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def open_blend(bpy, path: Path):
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    return bpy.data.objects


def key_names(ob) -> list[str]:
    keys = ob.data.shape_keys
    return [] if keys is None else [k.name for k in keys.key_blocks][1:]


def only_files(folder: Path) -> set[str]:
    """Every file in ``folder``, hidden temporary ones included."""
    return {p.name for p in folder.iterdir()}


# -- keys ---------------------------------------------------------------------------------------


def test_all_keys_onto_two_targets_match_the_api(bpy_module, api, scenes, scene_file, tmp_path):
    before = digest(scene_file)
    out = tmp_path / "out.blend"
    report = tmp_path / "report.json"
    result = succeeded(
        run_batch(
            scene_file, "--source", "Base", "--target", "Hero", "Hero2", "--all-keys",
            "--output", out, "--report", report,
        )
    )  # fmt: skip
    assert "'Hero2': key 'Puff'" in result.stdout
    assert only_files(tmp_path) == {"out.blend", "report.json"}
    assert digest(scene_file) == before  # the input is never changed

    objects = open_blend(bpy_module, out)
    written = {name: scenes.key_positions(objects[name], "Smile") for name in ("Hero", "Hero2")}
    assert key_names(objects["Hero"]) == key_names(objects["Hero2"]) == ["Smile", "Puff"]
    assert len(objects["Hero"].stretch_transfer_keys) == 2  # Ratio sliders came along
    open_blend(bpy_module, scene_file)
    for name in ("Hero", "Hero2"):
        objects = bpy_module.data.objects
        pending = api.compute_all_shape_keys(objects["Base"], objects[name])
        np.testing.assert_allclose(written[name], pending[0].local_positions, atol=1e-6)

    figures = json.loads(report.read_text())
    assert figures["status"] == "ok" and figures["exit_code"] == 0 and figures["error"] is None
    assert figures["keys"] == 4 and figures["keys_per_second"] > 0
    assert [t["target"] for t in figures["targets"]] == ["Hero", "Hero2"]
    for entry in figures["targets"]:
        assert [k["name"] for k in entry["keys"]] == ["Smile", "Puff"]
        for key in entry["keys"]:
            assert key["iterations"] >= 0 and key["seconds"] > 0 and key["converged"]
            assert 0 <= key["remaining_move"] <= 3e-6  # the default quality's stopping rule
            assert key["inverted_triangles"] == 0


def test_a_file_saved_in_edit_mode_is_transferred_as_saved(bpy_module, api, scene_file, tmp_path):
    objects = open_blend(bpy_module, scene_file)
    expected = api.compute_shape_key(objects["Base"], "Smile", objects["Hero"]).local_positions
    for ob in bpy_module.context.view_layer.objects:
        ob.select_set(ob.name in ("Base", "Hero"))
    bpy_module.context.view_layer.objects.active = objects["Hero"]
    bpy_module.ops.object.mode_set(mode="EDIT")  # both: Blender's multi-object Edit Mode
    editing = tmp_path / "editing.blend"
    bpy_module.ops.wm.save_as_mainfile(filepath=str(editing), check_existing=False, copy=True)
    bpy_module.ops.object.mode_set(mode="OBJECT")
    out = tmp_path / "out.blend"
    succeeded(run_batch(editing, *HEADS, "--key", "Smile", "--output", out))
    written = scenes_key(bpy_module, out, "Hero", "Smile")
    np.testing.assert_allclose(written, expected, atol=1e-6)


def scenes_key(bpy, path, object_name, key_name):
    import blender_scenes

    return blender_scenes.key_positions(open_blend(bpy, path)[object_name], key_name)


def test_other_topology_puts_a_key_on_a_target_of_its_own_mesh(bpy_module, scene_file, tmp_path):
    out, report = tmp_path / "out.blend", tmp_path / "report.json"
    arguments = ("--source", "Base", "--target", "HeroRemeshed", "--key", "Smile")
    succeeded(run_batch(scene_file, *arguments, "--other-topology", "--output", out,
                        "--report", report))  # fmt: skip
    [key] = json.loads(report.read_text())["targets"][0]["keys"]
    assert any("its own topology" in warning for warning in key["warnings"])
    quality = key["correspondence"]  # how well the target was bound to the source
    assert 0 <= quality["median_distance"] < 0.01 and quality["largest_distance"] < 0.05
    assert 0 <= quality["folded_share"] < 0.05
    target = open_blend(bpy_module, out)["HeroRemeshed"]
    assert target["stretch_transfer_binding"]["digest"]  # kept with it, for the next run
    import blender_scenes

    rest = blender_scenes.positions(target)
    smile = blender_scenes.key_positions(target, "Smile")
    assert len(smile) == len(target.data.vertices) > 507  # the target's own vertices
    moved = np.linalg.norm(smile - rest, axis=1)
    assert moved.max() > 1e-2 and np.isfinite(smile).all()
    assert (moved < 1e-6).mean() > 0.2  # what the smile leaves still stays still


# HeroRemeshed is Hero subdivided: its first vertices are Hero's, and so the Base's same ones.
LANDMARKS = {"HeroRemeshed": {"Chin": {"source": [3], "target": [3]},
                              "Crown": {"source": [250, 251], "target": [250, 251]},
                              "LandmarkNape": {"source": [400], "target": [400]}}}  # fmt: skip


def test_landmarks_from_a_file_are_written_as_groups_and_read_by_the_transfer(
    bpy_module, api, scene_file, tmp_path
):
    out, marks = tmp_path / "out.blend", tmp_path / "marks.json"
    marks.write_text(json.dumps(LANDMARKS))
    arguments = ("--source", "Base", "--target", "HeroRemeshed", "--key", "Smile")
    succeeded(run_batch(scene_file, *arguments, "--other-topology", "--landmarks", marks,
                        "--output", out))  # fmt: skip
    import blender_scenes

    objects = open_blend(bpy_module, out)
    source, target = objects["Base"], objects["HeroRemeshed"]
    assert api.landmark_groups(source, target) == ["LandmarkChin", "LandmarkCrown", "LandmarkNape"]
    for ob in (source, target):
        group = ob.vertex_groups["LandmarkCrown"]
        members = [v.index for v in ob.data.vertices if group.index in [g.group for g in v.groups]]
        assert members == [250, 251]
    by_file = blender_scenes.key_positions(target, "Smile")
    # The same landmarks set through the API, on the scene as it was: the same key, bitwise.
    objects = open_blend(bpy_module, scene_file)
    source, target = objects["Base"], objects["HeroRemeshed"]
    pairs = {k: (m["source"], m["target"]) for k, m in LANDMARKS["HeroRemeshed"].items()}
    api.set_landmarks(source, target, pairs)
    api.transfer_shape_key(source, "Smile", target, other_topology=True)
    assert np.array_equal(blender_scenes.key_positions(target, "Smile"), by_file)
    objects = open_blend(bpy_module, scene_file)  # and without them, another key
    api.transfer_shape_key(objects["Base"], "Smile", objects["HeroRemeshed"], other_topology=True)
    assert not np.array_equal(
        blender_scenes.key_positions(objects["HeroRemeshed"], "Smile"), by_file
    )


def test_landmarks_beyond_the_mesh_are_refused_by_name_and_nothing_written(scene_file, tmp_path):
    marks = tmp_path / "marks.json"
    marks.write_text(json.dumps({"HeroRemeshed": {"Chin": {"source": [3], "target": [10**6]}}}))
    result = run_batch(scene_file, "--source", "Base", "--target", "HeroRemeshed", "--key",
                       "Smile", "--other-topology", "--landmarks", marks, "--output",
                       tmp_path / "out.blend")  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    (line,) = error_lines(result)
    assert "Landmark 'LandmarkChin': 'HeroRemeshed' has vertices 0 to" in line, line
    assert only_files(tmp_path) == {"marks.json"}


def test_no_temporary_file_name_is_printed(scene_file, tmp_path):
    result = succeeded(
        run_batch(scene_file, *HEADS, "--key", "Puff", "--output", tmp_path / "o.blend")
    )
    assert "partial" not in result.stdout and "Saved copy" not in result.stdout
    assert f"Wrote '{tmp_path / 'o.blend'}'" in result.stdout


def test_replace_always_replaces(bpy_module, scene_file, tmp_path):
    long_name = "A smile as long as a summer afternoon, wider than any name may be"
    first, second = tmp_path / "first.blend", tmp_path / "second.blend"
    keys = ["--key", "Smile", "--name", long_name, "--replace"]
    succeeded(run_batch(scene_file, *HEADS, *keys, "--output", first))
    succeeded(run_batch(first, *HEADS, *keys, "--ratio", "0.5", "--output", second))
    (kept,) = key_names(open_blend(bpy_module, second)["Hero"])  # replaced, not added
    assert long_name.startswith(kept) and len(kept.encode()) == 63
    twice = tmp_path / "twice.blend"
    succeeded(run_batch(scene_file, *HEADS, "--key", "Smile", "--key", "Smile", "--replace",
                        "--output", twice))  # fmt: skip
    assert key_names(open_blend(bpy_module, twice)["Hero"]) == ["Smile"]


def test_one_key_with_the_panels_options(bpy_module, api, scenes, scene_file, tmp_path):
    out = tmp_path / "one.blend"
    options = ["--ratio", "0.5", "--pin-group", "pins", "--mask-group", "mask"]
    succeeded(
        run_batch(
            scene_file, "--source", "Base", "--target", "Hero", "--key", "Smile",
            "--name", "Half smile", *options, "--quality", "precise", "--method", "stretch",
            "--no-bending", "--output", out,
        )
    )  # fmt: skip
    hero = open_blend(bpy_module, out)["Hero"]
    assert key_names(hero) == ["Half smile"]
    key = hero.data.shape_keys.key_blocks["Half smile"]
    assert key.vertex_group == "mask" and key.value == 1.0
    written = scenes.key_positions(hero, "Half smile")
    pinned = [v.index for v in hero.data.vertices if any(g.group == 0 for g in v.groups)]
    open_blend(bpy_module, scene_file)
    expected = api.compute_shape_key(
        bpy_module.data.objects["Base"], "Smile", bpy_module.data.objects["Hero"],
        ratio=0.5, pin_group="pins", mask_group="mask", quality="precise", bending=False,
    ).local_positions  # fmt: skip
    np.testing.assert_allclose(written, expected, atol=1e-6)
    rest = scenes.positions(bpy_module.data.objects["Hero"])
    assert len(pinned) > 20
    np.testing.assert_allclose(written[pinned], rest[pinned], atol=1e-6)
    assert np.abs(written - rest).max() > 0.05  # and the rest did move


def test_key_pattern_and_deformed_object(bpy_module, scene_file, tmp_path):
    succeeded(
        run_batch(
            scene_file, "--source", "Base", "--target", "Hero", "--keys", "p*",
            "--output", tmp_path / "pattern.blend",
        )
    )  # fmt: skip
    succeeded(
        run_batch(
            scene_file, "--source", "Base", "--target", "Hero", "--deformed", "Sculpted",
            "--output", tmp_path / "deformed.blend",
        )
    )  # fmt: skip
    assert key_names(open_blend(bpy_module, tmp_path / "pattern.blend")["Hero"]) == ["Puff"]
    assert key_names(open_blend(bpy_module, tmp_path / "deformed.blend")["Hero"]) == ["Sculpted"]


# -- animation ----------------------------------------------------------------------------------


def test_frames_to_a_cache_that_plays_from_the_output_folder(
    bpy_module, extension, scenes, scene_file, tmp_path
):
    out_dir = tmp_path / "shots" / "sh010"
    out_dir.mkdir(parents=True)
    out = out_dir / "anim.blend"
    report = tmp_path / "anim.json"
    succeeded(
        run_batch(
            scene_file, "--source", "Arm", "--target", "ArmHero", "--frames", "1-6",
            "--output", out, "--report", report,
        )
    )  # fmt: skip
    cache_path = out_dir / "anim.ArmHero.pc2"
    assert only_files(out_dir) == {"anim.blend", "anim.ArmHero.pc2"}
    cache = extension.blender_data.point_cache.read_point_cache(cache_path)
    assert cache.positions.shape[0] == 6

    target = open_blend(bpy_module, out)["ArmHero"]
    modifier = target.modifiers["Stretch Transfer Cache"]
    # Stored relative to the output file (the input lies elsewhere), so the shot can move.
    assert modifier.filepath == "//anim.ArmHero.pc2"
    scene = bpy_module.context.scene
    for frame in (1, 4, 6, 9):
        scene.frame_set(frame)
        sample = cache.positions[min(frame, 6) - 1]
        np.testing.assert_allclose(scenes.evaluated_positions(target), sample, atol=1e-6)
    assert np.abs(cache.positions[5] - cache.positions[0]).max() > 1.0  # it does bend

    animation = json.loads(report.read_text())["targets"][0]["animation"]
    assert animation["frames"] == [1, 6] and animation["cache"] == str(cache_path)
    assert animation["frames_per_second"] > 0
    assert [f["frame"] for f in animation["per_frame"]] == [1, 2, 3, 4, 5, 6]
    moving = animation["per_frame"][1:]  # frame 1 is the rest pose: nothing to solve
    assert all(f["converged"] and f["inverted_triangles"] == 0 for f in moving)


def test_frames_as_keys_and_caches_in_their_own_folder(bpy_module, scene_file, tmp_path):
    caches = tmp_path / "caches"
    caches.mkdir()
    succeeded(
        run_batch(
            scene_file, "--source", "Arm", "--target", "ArmHero", "--frames", "2-4",
            "--as-shape-keys", "--output", tmp_path / "keys.blend",
        )
    )  # fmt: skip
    succeeded(
        run_batch(
            scene_file, "--source", "Arm", "--target", "ArmHero", "--frames", "2-4",
            "--cache-dir", caches, "--output", tmp_path / "cached.blend",
        )
    )  # fmt: skip
    target = open_blend(bpy_module, tmp_path / "keys.blend")["ArmHero"]
    assert key_names(target) == ["Arm frame 2", "Arm frame 3", "Arm frame 4"]
    assert not target.modifiers
    bpy_module.context.scene.frame_set(3)
    values = [k.value for k in target.data.shape_keys.key_blocks[1:]]
    assert values == [0.0, 1.0, 0.0]
    target = open_blend(bpy_module, tmp_path / "cached.blend")["ArmHero"]
    assert target.modifiers["Stretch Transfer Cache"].filepath == "//caches/cached.ArmHero.pc2"
    assert (caches / "cached.ArmHero.pc2").exists()


def test_targets_whose_names_clean_to_one_get_their_own_caches(bpy_module, scene_file, tmp_path):
    out = tmp_path / "anim.blend"
    arguments = ["--target", "ArmHero.L", "ArmHero_L", "--frames", "1-3", "--output", out]
    succeeded(run_batch(scene_file, "--source", "Arm", *arguments))
    caches = sorted(p.name for p in tmp_path.glob("*.pc2"))
    assert len(caches) == 2, caches
    objects = open_blend(bpy_module, out)
    played = {
        objects[n].modifiers["Stretch Transfer Cache"].filepath for n in ("ArmHero.L", "ArmHero_L")
    }
    assert played == {f"//{name}" for name in caches}


def test_the_blender_form_reads_arguments_after_the_double_dash(scene_file, tmp_path):
    """As ``blender --background scene.blend --python batch.py -- ...`` runs it.

    Blender has imported bpy, opened the file and enabled the installed extension before the
    script starts; the script must use that copy and that file, and leave by ``sys.exit``.
    """
    out = tmp_path / "blender_form.blend"
    driver = tmp_path / "as_blender.py"
    driver.write_text(
        f"""
import json, os, runpy, sys
from pathlib import Path
import bpy
sys.path.insert(0, {str(ROOT)!r})
from command_line import extension_loader
repo = Path({str(tmp_path / "repo")!r})
repo.mkdir()
extension_loader.enable(bpy, repo_module="user_installed", make_folder=lambda: repo,
                        reuse="none", default_set=True)
bpy.ops.wm.open_mainfile(filepath={str(scene_file)!r})
sys.argv = ["blender", "--background", {str(scene_file)!r}, "--python", {str(BATCH)!r},
            "--", "--source", "Base", "--target", "Hero", "--key", "Puff",
            "--output", {str(out)!r}]
try:
    runpy.run_path({str(BATCH)!r}, run_name="__main__")
    code = "no exit"
except SystemExit as leave:
    code = leave.code
repos = [r.module for r in bpy.context.preferences.extensions.repos]
print("RESULT", json.dumps({{"code": code, "repos": repos}}), flush=True)
os._exit(0)
"""
    )
    # The driver leaves with os._exit: its Blender session folder goes in tmp_path too.
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "user"), "TMPDIR": str(tmp_path)}
    result = subprocess.run(
        [sys.executable, str(driver)], capture_output=True, text=True, timeout=600, env=env
    )
    line = next(x for x in result.stdout.splitlines() if x.startswith("RESULT "))
    outcome = json.loads(line.removeprefix("RESULT "))
    assert outcome["code"] == 0, result.stdout + result.stderr
    assert "stretch_transfer_batch" not in outcome["repos"]  # the enabled copy was used
    assert out.exists()


def test_help_explains_every_option_and_exit_code():
    result = run_batch("--help")
    assert result.returncode == 0
    text = result.stdout
    for option in (
        "--source", "--target", "--key", "--all-keys", "--keys", "--deformed", "--name",
        "--frames", "--as-shape-keys", "--cache-dir", "--ratio", "--method", "--quality",
        "--pin-group", "--mask-group", "--keep-static", "--no-keep-static", "--bending",
        "--internal", "--accept-unconverged", "--replace", "--output", "--report", "--quiet",
    ):  # fmt: skip
        assert option in text, option
    for code in range(7):
        assert f"\n  {code}  " in text


# -- failures -----------------------------------------------------------------------------------

HEADS = ["--source", "Base", "--target", "Hero"]
BAD_RUNS = {
    "unknown option": (2, ["--all-keys", "--frobnicate"], "unrecognized arguments"),
    "no output": (2, ["--all-keys", "--output"], "expected one argument"),
    "nothing to do": (2, [], "nothing to transfer"),
    "ratio out of range": (2, ["--all-keys", "--ratio", "20"], r"ratio: expected a number in"),
    "frames backwards": (2, ["--frames", "9-3"], "comes before the first"),
    "frames not numbers": (2, ["--frames", "one-two"], "expected FIRST-LAST"),
    "frames beyond Blender's": (2, ["--frames", "1-2000000"], "frames: Blender's frames end at"),
    "empty key name": (2, ["--key", "Smile", "--name", ""], "The shape key name is empty"),
    "coordinates the solver refuses": (2, ["--source", "Base", "--target", "HeroNaN", "--key",
                                           "Smile"], "target_rest: 1 vertices have NaN"),
    "two key choices": (2, ["--all-keys", "--key", "Smile"], "not allowed with"),
    "unknown method": (2, ["--all-keys", "--method", "magic"], "invalid choice"),
    "missing object": (3, ["--source", "Nobody", "--target", "Hero", "--all-keys"], "'Nobody'"),
    "missing target": (3, ["--source", "Base", "--target", "Hero", "Villain", "--all-keys"],
                       "no object 'Villain'"),
    "unknown key": (3, ["--key", "Smirk"], "no shape key 'Smirk'"),
    "pattern matches none": (3, ["--keys", "brow*"], "matches the pattern 'brow\\*'"),
    "missing pin group": (3, ["--all-keys", "--pin-group", "nape"], "no vertex group 'nape'"),
    "mismatched meshes": (4, ["--source", "Base", "--target", "Cube", "--all-keys"],
                          "507 and 152 vertices .turn on Other Topology"),
    "a target the source does not cover": (4, ["--source", "Base", "--target", "Cube",
                                              "--all-keys", "--other-topology"],
                                           "the source does not cover the target"),
    "not a mesh": (4, ["--source", "Arm", "--target", "Arm rig", "--frames", "1-2"],
                   "not a mesh"),
    "source gains vertices mid-animation": (4, ["--source", "ArmBroken", "--target", "ArmHero",
                                                "--frames", "1-6"], "adds or removes vertices"),
}  # fmt: skip


@pytest.mark.parametrize("case", BAD_RUNS, ids=list(BAD_RUNS))
def test_bad_runs_exit_with_a_reason_and_write_nothing(case, scene_file, tmp_path):
    code, arguments, message = BAD_RUNS[case]
    if "--source" not in arguments:
        arguments = HEADS + arguments
    if "--output" not in arguments:
        arguments = [*arguments, "--output", tmp_path / "out.blend"]
    result = run_batch(scene_file, *arguments, "--report", tmp_path / "report.json")
    assert result.returncode == code, result.stdout + result.stderr
    (line,) = error_lines(result)  # one line says why
    assert re.search(message, line), line
    assert "out.blend" not in only_files(tmp_path)
    assert not [name for name in only_files(tmp_path) if name.startswith(".")]
    if code >= 3:  # parsed: the report tells what failed
        figures = json.loads((tmp_path / "report.json").read_text())
        assert figures["status"] == "failed" and figures["exit_code"] == code
        assert figures["error"] == line.split("error: ", 1)[1] and figures["output"] is None


def test_missing_and_unreadable_files(tmp_path):
    out = tmp_path / "o.blend"
    missing = run_batch(tmp_path / "nope.blend", *HEADS, "--all-keys", "--output", out)
    assert missing.returncode == 3 and "no .blend file" in error_lines(missing)[0]
    garbage = tmp_path / "garbage.blend"
    garbage.write_bytes(b"this is not a blend file\n" * 10)
    unreadable = run_batch(garbage, *HEADS, "--all-keys", "--output", out)
    assert unreadable.returncode == 3 and "cannot read" in error_lines(unreadable)[0]
    no_scene = run_batch(*HEADS, "--all-keys", "--output", out)
    assert no_scene.returncode == 2 and "give the .blend file" in error_lines(no_scene)[0]
    assert not out.exists()


def test_runs_leave_no_temporary_folders_behind(scene_file, tmp_path):
    # batch.py links this checkout into a temporary extension repository to enable it; a
    # thousand overnight runs must not leave a thousand folders.
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    out = tmp_path / "o.blend"
    succeeded(run_batch(scene_file, *HEADS, "--key", "Puff", "--output", out, tmpdir=scratch))
    failed = run_batch(scene_file, *HEADS, "--key", "Nope", "--output", out, tmpdir=scratch)
    assert failed.returncode != 0
    assert not list(scratch.iterdir())  # nor the bpy module's own session folder


def test_a_missing_output_folder_is_made_and_said_and_removed_again_when_the_run_fails(
    scene_file, tmp_path
):
    out = tmp_path / "out" / "shots" / "o.blend"
    result = succeeded(run_batch(scene_file, *HEADS, "--key", "Smile", "--output", out))
    assert out.is_file() and "Made the folder" in result.stdout
    failed = run_batch(scene_file, *HEADS, "--key", "Nope", "--output", tmp_path / "no" / "o.blend")
    assert failed.returncode != 0
    assert not (tmp_path / "no").exists()  # a failed run leaves no empty folder behind
    under_a_file = tmp_path / "afile"
    under_a_file.write_text("not a folder")
    refused = run_batch(scene_file, *HEADS, "--all-keys", "--output", under_a_file / "o.blend")
    assert refused.returncode == 6 and "no folder" in error_lines(refused)[0].lower()


REPORTS_OVER_INPUTS = {  # the report (in tmp_path, "SCENE" for the input), what the error says
    "the input .blend": ("SCENE", "is the input .blend file"),
    "not JSON": ("notes.txt", "not a .json file"),
    "another .blend": ("other.blend", "not a .json file"),
    "the output": ("o.blend", "not a .json file"),
}


@pytest.mark.parametrize("case", REPORTS_OVER_INPUTS, ids=list(REPORTS_OVER_INPUTS))
def test_a_report_over_an_input_or_not_json_is_refused_and_nothing_written(
    case, scene_file, tmp_path
):
    name, message = REPORTS_OVER_INPUTS[case]
    scene = tmp_path / "scene.blend"
    shutil.copy(scene_file, scene)
    for other in ("notes.txt", "other.blend"):
        (tmp_path / other).write_text("keep me")
    before = {p.name: digest(p) for p in tmp_path.iterdir()}
    report = scene if name == "SCENE" else tmp_path / name
    result = run_batch(scene, *HEADS, "--key", "Smile", "--output", tmp_path / "o.blend",
                       "--report", report)  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    (line,) = error_lines(result)
    assert message in line, line
    assert {p.name: digest(p) for p in tmp_path.iterdir()} == before


def test_a_second_run_writing_the_same_output_is_refused_while_the_first_holds_it(
    scene_file, tmp_path
):
    fcntl = pytest.importorskip("fcntl")
    out = tmp_path / "o.blend"
    succeeded(run_batch(scene_file, *HEADS, "--key", "Smile", "--output", out))
    before = digest(out)
    with open(tmp_path / ".o.blend.lock", "w") as held:  # what a run writing o.blend holds
        fcntl.lockf(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        result = run_batch(scene_file, *HEADS, "--key", "Puff", "--output", out)
    assert result.returncode == 6, result.stdout + result.stderr
    assert "another run is writing the output" in error_lines(result)[0]
    assert digest(out) == before
    succeeded(run_batch(scene_file, *HEADS, "--key", "Puff", "--output", out))  # once free
    assert only_files(tmp_path) == {"o.blend"}  # no lock left behind


def test_a_scene_never_runs_its_own_scripts_whatever_the_preferences_say(
    bpy_module, scene_file, tmp_path
):
    bpy = bpy_module
    marker = tmp_path / "script-ran"
    bpy.ops.wm.open_mainfile(filepath=str(scene_file), load_ui=False)
    text = bpy.data.texts.new("on_load.py")  # registered: runs when the file loads with scripts
    text.write(f"open({str(marker)!r}, 'w').write('ran')\n")
    text.use_module = True
    scene = tmp_path / "scripted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene), check_existing=False, copy=True)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    driver = tmp_path / "trusting.py"  # a user who allowed auto-run in the preferences
    driver.write_text(
        "import os, runpy, sys, bpy\n"
        "bpy.context.preferences.filepaths.use_scripts_auto_execute = True\n"
        "sys.argv = [sys.argv[1], '--', *sys.argv[2:]]\n"  # the Blender form: bpy is loaded
        "try:\n"
        "    runpy.run_path(sys.argv[0], run_name='__main__')\n"
        "except SystemExit as leave:  # the Blender form exits; bpy 4.2 crashes in shutdown\n"
        "    sys.stdout.flush()\n"
        "    os._exit(leave.code or 0)\n"
    )
    arguments = [scene, *HEADS, "--key", "Smile", "--output", tmp_path / "o.blend"]
    result = subprocess.run(
        [sys.executable, str(driver), str(BATCH), *map(str, arguments)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    succeeded(result)
    assert not marker.exists()


UNWRITABLE_OUTPUTS = {  # the arguments (paths in tmp_path), what the error says
    "report is a folder": (["--report", "taken.json"], "is a folder"),
    "report inside a file": (["--report", "afile/report.json"], "no folder"),
    "cache is a folder": (["--report", "../report.json"], "is a folder"),
    "cache folder is a file": (["--cache-dir", "afile"], "no folder"),
    "output is a folder named .blend": (["--output", "folder.blend"], "is a folder"),
}


@pytest.mark.parametrize("case", UNWRITABLE_OUTPUTS, ids=list(UNWRITABLE_OUTPUTS))
def test_every_output_path_is_checked_before_any_solve(case, scene_file, tmp_path):
    given, message = UNWRITABLE_OUTPUTS[case]
    tmp_path = tmp_path / "shot"  # the failure report of "cache is a folder" goes beside it
    tmp_path.mkdir()
    (tmp_path / "taken.json").mkdir()
    (tmp_path / "folder.blend").mkdir()
    (tmp_path / "afile").write_text("not a folder")
    if case == "cache is a folder":
        (tmp_path / "anim.ArmHero.pc2").mkdir()  # where the cache of anim.blend would go
    before = only_files(tmp_path)
    arguments = {"--output": "anim.blend"} | dict(zip(given[::2], given[1::2], strict=True))
    paths = [x for option, value in arguments.items() for x in (option, tmp_path / value)]
    result = run_batch(scene_file, "--source", "Arm", "--target", "ArmHero", "--frames", "1-3",
                       *paths)  # fmt: skip
    assert result.returncode == 6, result.stdout + result.stderr
    (line,) = error_lines(result)
    assert message in line.lower(), line
    assert "frame" not in result.stdout  # nothing was solved
    assert only_files(tmp_path) == before  # nor written


def test_writing_over_the_input_keeps_its_original_as_blend1(bpy_module, scene_file, tmp_path):
    scene, backup = tmp_path / "scene.blend", tmp_path / "scene.blend1"
    shutil.copy(scene_file, scene)
    original = digest(scene)
    succeeded(run_batch(scene, *HEADS, "--key", "Smile", "--output", scene))
    assert digest(backup) == original  # Blender's own convention for a file saved over
    assert key_names(open_blend(bpy_module, scene)["Hero"]) == ["Smile"]
    assert key_names(open_blend(bpy_module, backup)["Hero"]) == []
    before = digest(scene), digest(backup)
    failed = run_batch(scene, *HEADS, "--key", "Nope", "--output", scene)
    assert failed.returncode == 3
    assert (digest(scene), digest(backup)) == before  # a failed run changes neither
    assert only_files(tmp_path) == {"scene.blend", "scene.blend1"}


def test_help_and_docs_say_one_thing_about_writing_over_the_input():
    text = " ".join(run_batch("--help").stdout.split())
    docs = " ".join((ROOT / "docs" / "batch.md").read_text().split())
    for said in (text, docs):
        assert "is never changed" not in said and "never touched" not in said
        assert "kept as FILE.blend1" in said


def test_a_target_sharing_the_sources_mesh_is_refused_and_nothing_written(
    bpy_module, scene_file, tmp_path
):
    out = tmp_path / "out.blend"
    result = run_batch(
        scene_file, "--source", "Base", "--target", "Hero", "BaseTwin", "--all-keys",
        "--replace", "--output", out,
    )  # fmt: skip
    assert result.returncode == 4, result.stdout + result.stderr
    (line,) = error_lines(result)
    assert "'BaseTwin' shares its mesh with the source 'Base'" in line
    assert not out.exists() and only_files(tmp_path) == set()


def test_two_targets_on_one_mesh_get_each_key_once(bpy_module, scene_file, tmp_path):
    out, report = tmp_path / "out.blend", tmp_path / "report.json"
    result = succeeded(
        run_batch(
            scene_file, "--source", "Base", "--target", "Hero", "HeroTwin", "--key", "Smile",
            "--output", out, "--report", report,
        )
    )  # fmt: skip
    assert "'HeroTwin' shares its mesh with 'Hero'" in result.stdout
    objects = open_blend(bpy_module, out)
    assert key_names(objects["HeroTwin"]) == key_names(objects["Hero"]) == ["Smile"]
    entries = json.loads(report.read_text())["targets"]
    assert [[k["name"] for k in e["keys"]] for e in entries] == [["Smile"], ["Smile"]]
    assert any("shares its mesh" in w for w in entries[1]["keys"][0]["warnings"])


def test_a_target_linked_from_a_library_is_refused_and_nothing_written(scene_file, tmp_path):
    out = tmp_path / "out.blend"
    result = run_batch(
        scene_file, "--source", "Base", "--target", "LibHead", "--key", "Smile", "--output", out
    )
    assert result.returncode == 4, result.stdout + result.stderr
    (line,) = error_lines(result)
    assert "'LibHead' is linked from the library" in line and "would not be saved" in line
    assert only_files(tmp_path) == set()


def test_a_failed_rerun_keeps_the_previous_output_and_cache(scene_file, tmp_path):
    out = tmp_path / "anim.blend"
    arguments = ["--target", "ArmHero", "--frames", "1-6", "--output", out]
    succeeded(run_batch(scene_file, "--source", "Arm", *arguments))
    cache = tmp_path / "anim.ArmHero.pc2"
    before = digest(out), digest(cache)
    failed = run_batch(scene_file, "--source", "ArmBroken", *arguments)
    assert failed.returncode == 4
    assert (digest(out), digest(cache)) == before
    assert only_files(tmp_path) == {"anim.blend", "anim.ArmHero.pc2"}


# -- signals: never a mixed state ------------------------------------------------------------------

SIGNAL_DRIVER = """
import builtins, os, runpy, signal, sys, tempfile
when, nth, name = os.environ["SIGNAL_WHEN"], int(os.environ["SIGNAL_NTH"]), os.environ["SIGNAL"]
owner, attribute = {"print": (builtins, "print"), "replace": (os, "replace"),
                    "mkstemp": (tempfile, "mkstemp")}[when]
real = getattr(owner, attribute)
calls = 0
def then_signal(*args, **kwargs):
    global calls
    result = real(*args, **kwargs)
    if when != "print" or "(2/" in " ".join(map(str, args)):  # print: between two frames
        calls += 1
        if calls == nth:
            real_print = builtins.print if when != "print" else real
            real_print("SIGNAL SENT", file=sys.stderr, flush=True)
            os.kill(os.getpid(), getattr(signal, name))
    return result
setattr(owner, attribute, then_signal)
sys.argv = [sys.argv[1], *sys.argv[2:]]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def run_with_a_signal(scene_file, folder, reports, when, nth, name, scratch):
    """batch.py under the bpy module, sent ``name`` right after the ``nth`` call of ``when``."""
    driver = reports / "driver.py"
    driver.write_text(SIGNAL_DRIVER)
    env = {
        **os.environ, "SIGNAL_WHEN": when, "SIGNAL_NTH": str(nth), "SIGNAL": name,
        "TMPDIR": str(scratch), "BLENDER_USER_RESOURCES": str(reports / "user"),
    }  # fmt: skip
    arguments = [
        scene_file, "--source", "Arm", "--target", "ArmHero", "--frames", "1-3", "--ratio",
        "0.5", "--output", folder / "anim.blend", "--report", reports / "report.json",
    ]  # fmt: skip
    return subprocess.run(
        [sys.executable, str(driver), str(BATCH), *map(str, arguments)],
        capture_output=True, text=True, timeout=600, env=env,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    ("when", "name"),
    [("print", "SIGTERM"), ("print", "SIGINT"), ("mkstemp", "SIGTERM"), ("replace", "SIGTERM")],
    ids=["SIGTERM while solving", "SIGINT while solving", "SIGTERM at each new file",
         "SIGTERM at each rename"],
)  # fmt: skip
def test_a_signal_at_any_moment_leaves_the_output_as_before_or_complete(
    scene_file, tmp_path, when, name
):
    folder, reports = tmp_path / "shot", tmp_path / "reports"
    folder.mkdir(), reports.mkdir()
    files = ("anim.blend", "anim.ArmHero.pc2")
    # A previous run's outputs are there; the complete new run's cache is known.
    reference = tmp_path / "reference"
    reference.mkdir()
    previous = ["--source", "Arm", "--target", "ArmHero", "--frames", "1-3"]
    succeeded(run_batch(scene_file, *previous, "--output", folder / "anim.blend"))
    succeeded(run_batch(scene_file, *previous, "--ratio", "0.5", "--output",
                        reference / "anim.blend"))  # fmt: skip
    pristine = tmp_path / "pristine"
    shutil.copytree(folder, pristine)
    before = {f: digest(folder / f) for f in files}
    complete_cache = digest(reference / "anim.ArmHero.pc2")
    nth = 1
    while True:
        shutil.rmtree(folder)
        shutil.copytree(pristine, folder)  # every run starts from the previous run's outputs
        scratch = tmp_path / f"tmp{nth}"
        scratch.mkdir()
        result = run_with_a_signal(scene_file, folder, reports, when, nth, name, scratch)
        sent = "SIGNAL SENT" in result.stderr
        now = {f: digest(folder / f) for f in files if (folder / f).exists()}
        assert set(now) == set(files), (nth, sorted(only_files(folder)))
        if now != before:  # then all of it is the new run's
            assert now["anim.blend"] != before["anim.blend"], (nth, result.stderr)
            assert now["anim.ArmHero.pc2"] == complete_cache, (nth, result.stderr)
        assert only_files(folder) == set(files), (nth, only_files(folder))  # no hidden files
        assert not list(scratch.iterdir()), (nth, list(scratch.iterdir()))  # no temporary folder
        if not sent:
            assert result.returncode == 0, result.stderr
            break
        report = json.loads((reports / "report.json").read_text())
        if result.returncode == 0:  # it came after the last file, the report: too late to stop
            assert report["status"] == "ok" and now != before, (nth, report["status"])
        else:
            code = {"SIGTERM": 128 + 15, "SIGINT": 128 + 2}[name]
            assert result.returncode == code, (nth, result.returncode, result.stderr[-2000:])
            assert report["status"] == "interrupted", (nth, report["status"])
        if now == before:  # an interruption before the last rename changes nothing
            assert report["output"] is None
        if when == "print":
            break
        nth += 1
    assert nth > {"print": 0, "mkstemp": 8, "replace": 3}[when], nth  # every step was tried


@pytest.mark.slow
def test_a_kill_at_any_rename_leaves_every_output_whole_and_the_next_run_tidies(
    bpy_module, scene_file, tmp_path
):
    """SIGKILL (how Flamenco cancels a task) cannot be deferred: at any moment of the final
    write each output path must still hold a whole file, and hidden leftovers must go."""
    folder, reports = tmp_path / "shot", tmp_path / "reports"
    folder.mkdir(), reports.mkdir()
    files = ("anim.blend", "anim.ArmHero.pc2")
    previous = ["--source", "Arm", "--target", "ArmHero", "--frames", "1-3"]
    succeeded(run_batch(scene_file, *previous, "--output", folder / "anim.blend"))
    pristine = tmp_path / "pristine"
    shutil.copytree(folder, pristine)
    before = {f: digest(folder / f) for f in files}
    reference = tmp_path / "reference"
    reference.mkdir()
    succeeded(run_batch(scene_file, *previous, "--ratio", "0.5", "--output",
                        reference / "anim.blend"))  # fmt: skip
    caches = {before["anim.ArmHero.pc2"], digest(reference / "anim.ArmHero.pc2")}
    nth = 1
    while True:
        shutil.rmtree(folder)
        shutil.copytree(pristine, folder)
        scratch = tmp_path / f"tmp{nth}"
        scratch.mkdir()
        result = run_with_a_signal(scene_file, folder, reports, "replace", nth, "SIGKILL", scratch)
        if "SIGNAL SENT" not in result.stderr:
            assert result.returncode == 0, result.stderr
            break
        assert result.returncode == -9, (nth, result.returncode, result.stderr[-2000:])
        assert set(files) <= only_files(folder), (nth, sorted(only_files(folder)))
        now = {f: digest(folder / f) for f in files}
        if now["anim.blend"] != before["anim.blend"]:  # then the whole new one: it opens
            assert "ArmHero" in open_blend(bpy_module, folder / "anim.blend"), nth
        assert now["anim.ArmHero.pc2"] in caches, nth  # the old cache or the whole new one
        rerun = run_batch(scene_file, *previous, "--output", folder / "anim.blend")
        succeeded(rerun)
        assert only_files(folder) == set(files), (nth, sorted(only_files(folder)))
        nth += 1
    assert nth > 3, nth  # the final write's renames were each tried
