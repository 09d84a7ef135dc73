# SPDX-License-Identifier: GPL-3.0-or-later
"""The main job on a built-in example: Suzanne's expressions onto a re-sculpted Suzanne.

    python scripts/run_demo.py --output out                       # `make demo` (bpy module)
    blender --background --python scripts/run_demo.py -- --output out

Builds Blender's own Suzanne (smoothed once), gives it two expression keys ("Smile", "Puff") and
a sculpted copy ("Ears back"), and makes a re-sculpted head from it: all in code, deterministic.
Then, through the extension's ``api.py`` as a script would: every shape key of the source onto
the new head in one run, and the sculpted copy as one more key. It writes

- ``DIR/demo.blend``: the scene, with the transferred keys (and their Ratio sliders);
- ``DIR/demo.png``: source S, source deformed S~, target T and target deformed T~, rendered
  headless with Cycles on the CPU (the engine that renders without a GPU context);
- ``DIR/demo.json``: the solver's report for every key.

The extension is loaded from this checkout (a temporary extensions repository pointing at it),
unless Blender already has Stretch Transfer enabled, in which case that copy is used.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO_REPO_MODULE = "stretch_transfer_demo"

# ``blender --python`` does not put these folders on the path.
for folder in (ROOT, ROOT / "scripts"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
import temporary_folders  # noqa: E402

from command_line import extension_loader  # noqa: E402


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", required=True, type=Path, help="folder for the results")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples (default 16)")
    parser.add_argument("--width", type=int, default=1200, help="picture width in pixels")
    parser.add_argument("--no-render", action="store_true", help="skip the picture")
    return parser.parse_args(argv)


def script_arguments() -> list[str]:
    """Arguments after ``--`` under ``blender --python``; all of them under plain Python."""
    return sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]


def import_bpy():
    """bpy, with Blender's user folder in a temporary directory when we start it ourselves."""
    if "bpy" not in sys.modules:
        if "BLENDER_USER_RESOURCES" not in os.environ:
            os.environ["BLENDER_USER_RESOURCES"] = str(temporary_folders.make("st-demo-"))
    import bpy

    return bpy


def enable_extension(bpy):
    """The extension's ``api`` module: an enabled Stretch Transfer, else this checkout's."""
    extension = extension_loader.enable(
        bpy,
        ROOT,
        repo_module=DEMO_REPO_MODULE,
        make_folder=lambda: temporary_folders.make("st-demo-repo-"),
        reuse="any",
    )
    return extension_loader.api_module(extension)


# -- the example, in code -------------------------------------------------------------------------


def falloff(np, points, centre, radius):
    """Smooth bump: 1 at ``centre``, 0 from ``radius`` on (compact, so the rest stays exact)."""
    reach = ((points - np.asarray(centre)) ** 2).sum(axis=1) / radius**2
    return (np.clip(1.0 - reach, 0.0, 1.0) ** 2)[:, None]


def smile(np, p):
    """Mouth corners up, back and out."""
    weight = falloff(np, p, (0.0, -0.8, -0.5), 0.75)
    corner = np.abs(p[:, [0]])
    return p + weight * np.hstack([0.15 * p[:, [0]], 0.12 * corner, 0.45 * corner])


def puff(np, p):
    """Cheeks blown out."""
    out = p.copy()
    for side in (-1.0, 1.0):
        weight = falloff(np, p, (0.55 * side, -0.55, -0.25), 0.55)
        out += weight * np.array([0.30 * side, -0.15, 0.0])
    return out


def ears_back(np, p):
    """Both ears turned 35 degrees backwards about vertical axes at their roots."""
    out = p.copy()
    for side in (-1.0, 1.0):
        weight = np.clip((side * p[:, 0] - 0.75) / 0.35, 0.0, 1.0)
        angle = np.radians(35.0) * weight * side
        x, y = p[:, 0] - 0.75 * side, p[:, 1]
        rotated_x = 0.75 * side + x * np.cos(angle) - y * np.sin(angle)
        rotated_y = x * np.sin(angle) + y * np.cos(angle)
        mask = weight > 0
        out[mask, 0], out[mask, 1] = rotated_x[mask], rotated_y[mask]
    return out


def resculpt(np, p):
    """Another head, same topology: taller, wider jaw, bigger ears, longer nose."""
    out = p.copy()
    out[:, 2] *= 1.12
    jaw = np.clip(-p[:, 2], 0.0, None)
    out[:, 0] *= 1.0 + 0.18 * jaw
    ear = np.clip((np.abs(p[:, 0]) - 0.85) / 0.5, 0.0, 1.0)
    out[:, 0] += np.sign(p[:, 0]) * 0.35 * ear**2
    out[:, 2] += 0.15 * ear**2
    out += falloff(np, p, (0.0, -0.85, 0.05), 0.35) * np.array([0.0, -0.25, -0.05])
    return out


def build_scene(bpy, np):
    """Source (with keys), its sculpted copy, and the re-sculpted target."""
    import bmesh

    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    rough = bpy.data.meshes.new("rough")
    bm.to_mesh(rough)
    bm.free()
    helper = bpy.data.objects.new("rough", rough)
    bpy.context.scene.collection.objects.link(helper)
    helper.modifiers.new("Smooth", "SUBSURF").levels = 1
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(helper.evaluated_get(depsgraph))
    bpy.data.objects.remove(helper)
    bpy.data.meshes.remove(rough)

    rest = np.array([v.co[:] for v in mesh.vertices])

    def mesh_object(name, positions):
        data = mesh.copy()
        data.name = name
        data.vertices.foreach_set("co", positions.astype(np.float32).ravel())
        data.polygons.foreach_set("use_smooth", [True] * len(data.polygons))
        data.update()
        ob = bpy.data.objects.new(name, data)
        bpy.context.scene.collection.objects.link(ob)
        return ob

    source = mesh_object("Suzanne", rest)
    source.shape_key_add(name="Basis", from_mix=False)
    for name, shape in (("Smile", smile), ("Puff", puff)):
        key = source.shape_key_add(name=name, from_mix=False)
        key.points.foreach_set("co", shape(np, rest).astype(np.float32).ravel())
        key.value = 0.0
    sculpted = mesh_object("Ears back", ears_back(np, rest))
    target = mesh_object("New head", resculpt(np, rest))
    return source, sculpted, target


def run_transfer(api, source, sculpted, target) -> list:
    started = time.perf_counter()
    outcomes = api.transfer_all_shape_keys(source, target)
    outcomes.append(api.transfer_shape_key(source, sculpted, target))
    print(f"Transferred {len(outcomes)} keys in {time.perf_counter() - started:.2f} s:")
    for outcome in outcomes:
        info = outcome.info
        print(
            f"  {outcome.key.name:<10} {info.iterations:4d} iterations, still moving "
            f"{info.remaining_move:.0e} of the size, {info.seconds.get('total', 0.0):.2f} s"
        )
        for warning in outcome.warnings:
            print(f"    warning: {warning}")
    return outcomes


# -- the picture ----------------------------------------------------------------------------------


def show_with_keys(bpy, ob, name, values):
    """A copy of ``ob`` (own mesh and keys) showing ``values`` of its keys, for the picture."""
    copy = ob.copy()
    copy.data = ob.data.copy()
    copy.name = name
    bpy.context.scene.collection.objects.link(copy)
    for key in copy.data.shape_keys.key_blocks[1:]:
        key.value = values.get(key.name, 0.0)
    return copy


def material(bpy, name, colour):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):  # 5.0 materials always use nodes (the flag is deprecated)
        mat.use_nodes = True
    shader = mat.node_tree.nodes.get("Principled BSDF")
    shader.inputs["Base Color"].default_value = (*colour, 1.0)
    shader.inputs["Roughness"].default_value = 0.55
    return mat


def label(bpy, text, location, mat):
    curve = bpy.data.curves.new(f"label {text}", "FONT")
    curve.body = text
    curve.align_x = "CENTER"
    curve.size = 0.42
    ob = bpy.data.objects.new(f"label {text}", curve)
    ob.location = location
    ob.rotation_euler = (1.5708, 0.0, 0.0)  # stand up, facing the camera (-y)
    ob.data.materials.append(mat)
    ob.visible_shadow = False  # no letters on the heads below
    bpy.context.scene.collection.objects.link(ob)


# The picture: two rows of two heads, each head large enough that the expression keys (the
# smile's raised mouth corners, the puffed cheeks) can be seen, not only the ears.
COLUMN_SPACING, ROW_SPACING = 3.9, 3.5
FRAME_WIDTH = 2 * COLUMN_SPACING + 0.3
FRAME_HEIGHT = 2 * ROW_SPACING + 0.5


def stage_picture(bpy, np, source, sculpted, target) -> None:
    """S and S~ above, T and T~ below (the paper's Figure 1, folded), with camera, lights and
    labels.

    S~ shows the source's two keys and the sculpted copy's ears together (the sculpt joins the
    display copy as a key); T~ shows the three transferred keys.
    """
    mix = {"Smile": 1.0, "Puff": 1.0, sculpted.name: 1.0}
    deformed = show_with_keys(bpy, source, "Suzanne deformed", mix)
    ears = deformed.shape_key_add(name=sculpted.name, from_mix=False)
    sculpt = np.array([v.co[:] for v in sculpted.data.vertices], dtype=np.float32)
    ears.points.foreach_set("co", sculpt.ravel())
    ears.value = 1.0
    panels = [
        (source, "S  source", (0.36, 0.37, 0.40)),
        (deformed, "S~  deformed", (0.15, 0.25, 0.55)),
        (target, "T  target", (0.45, 0.35, 0.26)),
        (show_with_keys(bpy, target, "New head deformed", mix), "T~  result", (0.75, 0.28, 0.08)),
    ]
    sculpted.hide_render = True
    dark = material(bpy, "label", (0.05, 0.05, 0.05))
    for index, (ob, text, colour) in enumerate(panels):
        column, row = index % 2, index // 2
        x, z = (column - 0.5) * COLUMN_SPACING, (0.5 - row) * ROW_SPACING + 0.25
        ob.location = (x, 0.0, z)
        ob.rotation_euler = (0.15, 0.0, -0.45)  # a little from below: mouth corners and cheeks
        ob.data.materials.clear()
        ob.data.materials.append(material(bpy, text, colour))
        label(bpy, text, (x, -1.2, z - 1.6), dark)

    scene = bpy.context.scene
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = FRAME_WIDTH
    camera.location = (0.0, -20.0, 0.0)
    camera.rotation_euler = (1.5708, 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    for name, energy, rotation in (("Key", 3.5, (0.9, 0.0, -0.6)), ("Fill", 1.0, (1.2, 0.0, 0.9))):
        sun = bpy.data.objects.new(name, bpy.data.lights.new(name, "SUN"))
        sun.data.energy = energy
        sun.rotation_euler = rotation
        scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    scene.world = world


def render(bpy, path: Path, width: int, samples: int) -> None:
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = True  # smooth shading compresses well; noise does not
    scene.render.dither_intensity = 0.0  # dithering is noise too
    scene.render.resolution_x = width
    scene.render.resolution_y = round(width * FRAME_HEIGHT / FRAME_WIDTH)
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def main() -> int:
    args = parse_arguments(script_arguments())
    bpy = import_bpy()
    import numpy as np

    api = enable_extension(bpy)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    source, sculpted, target = build_scene(bpy, np)
    try:
        outcomes = run_transfer(api, source, sculpted, target)
    except api.StretchTransferError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1

    output = args.output.resolve()
    output.mkdir(parents=True, exist_ok=True)
    report = {o.key.name: o.info.as_dict() for o in outcomes}
    (output / "demo.json").write_text(json.dumps(report, indent=1, default=float))
    stage_picture(bpy, np, source, sculpted, target)
    bpy.context.preferences.filepaths.save_version = 0  # no demo.blend1 beside it
    bpy.ops.wm.save_as_mainfile(filepath=str(output / "demo.blend"), check_existing=False)
    print(f"Saved {output / 'demo.blend'}")
    if not args.no_render:
        started = time.perf_counter()
        render(bpy, output / "demo.png", args.width, args.samples)
        print(f"Rendered {output / 'demo.png'} in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    code = main()
    if sys.modules["bpy"].app.binary_path == "":
        # The bpy module: leave without Python's shutdown, where bpy 4.2 can crash
        # (see scripts/run_pytest.py).
        temporary_folders.leave(code)
    temporary_folders.remove_all()
    if code:
        sys.exit(code)
