# SPDX-License-Identifier: GPL-3.0-or-later
"""Regenerate the README's pictures in docs/pictures/, headless, with the bpy module.

    python scripts/make_pictures.py            # what `make pictures` runs (.venv, Blender 5.0)
    python scripts/make_pictures.py --only panel

Pictures:
- ``makehuman_crosspose.png``: a target standing in another rest pose (T-pose) gets the
  source's bent elbow, our stretch transfer beside the plain deformation-gradient transfer,
  each with its error ``rel`` (bench/procedural_meshes.py) under it.
- ``makehuman_other_topology.png``: MakeHuman's base mesh waving, transferred onto a proxy of
  its own mesh fitted to another body: ours beside Blender's Surface Deform (SD) bound to the
  source after a Shrinkwrap, and bound to the source as our registration fits it, each with
  its ``rel``.
- ``makehuman_pose.png`` and ``ict_face_expression.png``: the shared real meshes
  (``../shared/data``) side by side: source, source deformed, target, the result of the solver
  (``solver.Transfer``), and the data set's own reference for the target. Rendered with Cycles
  on the CPU, the one engine of the bpy module that renders without a GPU context (Workbench and
  EEVEE fail headless here with an EGL error).
- ``demo.png``: the picture that ``scripts/run_demo.py`` renders of the built-in Suzanne
  example (the demo is run into a temporary folder), re-encoded smaller.
- ``panel.svg``: the extension's sidebar panel as a diagram. The bpy module has no window to
  screenshot, so the panel's own ``draw()`` runs against a recording layout and the recorded
  rows (labels, properties with their current values, buttons) are drawn as SVG. It shows what
  the panel contains, not how Blender's theme paints it; the README says so.

The ICT-FaceKit picture is derived from MIT-licensed data: ``docs/pictures/LICENSE.ICT-FaceKit.txt``
carries its notice. The MakeHuman meshes are CC0.
"""

from __future__ import annotations

import argparse
import html
import importlib
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
PICTURES = ROOT / "docs" / "pictures"

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(ROOT / "scripts") not in sys.path:  # also loaded by path, from the tests
    sys.path.insert(0, str(ROOT / "scripts"))
if str(ROOT / "bench") not in sys.path:  # the benchmark cases' error measure
    sys.path.append(str(ROOT / "bench"))
import temporary_folders  # noqa: E402

from command_line import extension_loader  # noqa: E402

# Colours (linear RGB) of the panels: inputs in greys and blue, the result stands out.
SOURCE_COLOUR = (0.30, 0.32, 0.36)
DEFORMED_COLOUR = (0.08, 0.17, 0.45)
TARGET_COLOUR = (0.40, 0.30, 0.22)
RESULT_COLOUR = (0.70, 0.22, 0.04)
REFERENCE_COLOUR = (0.16, 0.32, 0.16)
BACKGROUND = (0.92, 0.92, 0.92)
# Bits kept per colour channel in the saved PNGs: 5 keeps shading smooth to the eye and makes
# the files about five times smaller than Blender's own 8-bit PNGs.
PNG_BITS = 5


@dataclass
class Panel:
    """One mesh of a side-by-side picture."""

    title: str
    positions: np.ndarray  # (n, 3), the data set's y-up axes
    colour: tuple[float, float, float]
    polygons: tuple[np.ndarray, np.ndarray] | None = None  # its own (sizes, indices), if any


def import_bpy():
    """bpy with Blender's user folder in a temporary directory (nothing under ~/.config)."""
    if "bpy" not in sys.modules:
        if "BLENDER_USER_RESOURCES" not in os.environ:
            os.environ["BLENDER_USER_RESOURCES"] = str(temporary_folders.make("st-pictures-"))
    return importlib.import_module("bpy")


def y_up_to_z_up(positions: np.ndarray) -> np.ndarray:
    """Data sets are y-up, facing +z; Blender is z-up: the faces then look at -y (the camera)."""
    p = np.asarray(positions, dtype=np.float64)
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)


def use_nodes(datablock) -> None:
    """Node-based shading: to be switched on before Blender 5.0, always on from 5.0."""
    bpy = import_bpy()
    if bpy.app.version < (5, 0, 0):
        datablock.use_nodes = True


def mesh_object(bpy, name: str, positions: np.ndarray, sizes, indices, colour):
    """A smooth-shaded mesh object from arrays, with a plain coloured material."""
    sizes = np.asarray(sizes, dtype=np.int32)
    indices = np.asarray(indices, dtype=np.int32)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(positions))
    mesh.vertices.foreach_set("co", positions.astype(np.float32).ravel())
    mesh.loops.add(len(indices))
    mesh.loops.foreach_set("vertex_index", indices)
    mesh.polygons.add(len(sizes))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    mesh.polygons.foreach_set("loop_start", starts)
    mesh.polygons.foreach_set("use_smooth", np.ones(len(sizes), dtype=bool))
    mesh.update(calc_edges=True)
    mesh.validate()
    material = bpy.data.materials.new(name)
    use_nodes(material)
    shader = material.node_tree.nodes.get("Principled BSDF")
    shader.inputs["Base Color"].default_value = (*colour, 1.0)
    shader.inputs["Roughness"].default_value = 0.6
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def text_object(bpy, text: str, location, size: float):
    """A flat dark caption facing the camera (-y)."""
    curve = bpy.data.curves.new(f"label {text}", type="FONT")
    curve.body = text
    curve.size = size
    curve.align_x = "CENTER"
    curve.align_y = "TOP"
    material = bpy.data.materials.new(f"label {text}")
    material.diffuse_color = (0.05, 0.05, 0.05, 1.0)
    use_nodes(material)
    material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (
        0.02,
        0.02,
        0.02,
        1.0,
    )
    curve.materials.append(material)
    obj = bpy.data.objects.new(f"label {text}", curve)
    obj.location = location
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def setup_render(bpy, width: int, height: int, samples: int) -> None:
    """Cycles on the CPU, small and quick, 8-bit RGB PNG with maximum compression."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.use_denoising = True
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.image_settings.color_depth = "8"
    scene.render.image_settings.compression = 0  # a temporary file, re-encoded smaller
    scene.view_settings.view_transform = "Standard"
    world = bpy.data.worlds.new("background")
    use_nodes(world)
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*BACKGROUND, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.9
    scene.world = world


def render_side_by_side(
    panels: list[Panel],
    sizes,
    indices,
    output: Path,
    width: int = 1000,
    samples: int = 24,
    framed_by: float = 0.0,
) -> Path:
    """Render the panels in a row, front view, orthographic, each with its title beneath.

    ``framed_by`` (a percentage) frames each panel without that share of its vertices at
    either end: a result with a few vertices flung far out is shown, cut off, at the scale of
    the others.
    """
    bpy = import_bpy()
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    placed = [y_up_to_z_up(panel.positions) for panel in panels]

    def span(p: np.ndarray, axis: int) -> tuple[float, float]:
        low, high = np.percentile(p[:, axis], [framed_by, 100.0 - framed_by])
        return float(low), float(high)

    widths = [np.subtract(*span(p, 0)[::-1]) for p in placed]
    gap = 0.12 * max(widths)
    top = max(span(p, 2)[1] for p in placed)
    bottom = min(span(p, 2)[0] for p in placed)
    height = top - bottom
    label_size = 0.07 * height
    x = 0.0
    left, right = 0.0, 0.0
    labels = []
    for panel, positions, panel_width in zip(panels, placed, widths, strict=True):
        centre_x = x + panel_width / 2
        shifted = positions - [span(positions, 0)[0] + panel_width / 2 - centre_x, 0.0, 0.0]
        own = panel.polygons or (sizes, indices)
        mesh_object(bpy, panel.title, shifted, *own, panel.colour)
        labels.append(
            text_object(bpy, panel.title, (centre_x, 0.0, bottom - 0.04 * height), label_size)
        )
        x += panel_width + gap
    bpy.context.view_layer.update()
    for label in labels:  # captions may be wider than their mesh
        left = min(left, label.location.x - label.dimensions.x / 2)
        right = max(right, label.location.x + label.dimensions.x / 2)
    right = max(right, x - gap)
    total_width = right - left
    frame_bottom = bottom - 0.04 * height - 1.5 * label_size
    frame_height = top - frame_bottom
    margin = 1.04
    image_height = round(width * frame_height / total_width * margin / 2) * 2
    setup_render(bpy, width, image_height, samples)

    camera_data = bpy.data.cameras.new("camera")
    camera_data.type = "ORTHO"
    camera_data.ortho_scale = total_width * margin
    camera = bpy.data.objects.new("camera", camera_data)
    camera.location = ((left + right) / 2, -10.0 * height, (top + frame_bottom) / 2)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)
    camera_data.clip_end = 100.0 * height
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera

    sun_data = bpy.data.lights.new("sun", type="SUN")
    sun_data.energy = 2.5
    sun_data.angle = math.radians(20)
    sun = bpy.data.objects.new("sun", sun_data)
    sun.rotation_euler = (math.radians(60), math.radians(-25), math.radians(-20))
    bpy.context.scene.collection.objects.link(sun)

    with tempfile.TemporaryDirectory(prefix="st-render-") as folder:
        rendered = Path(folder) / "render.png"
        bpy.context.scene.render.filepath = str(rendered)
        bpy.ops.render.render(write_still=True)
        save_small_png(rendered, output)
    return output


def save_small_png(rendered: Path, output: Path) -> None:
    """Re-encode a PNG that Blender wrote with ``PNG_BITS`` bits per channel (a smaller file)."""
    bpy = import_bpy()
    image = bpy.data.images.load(str(rendered))
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    rgb = np.round(pixels.reshape(height, width, 4)[::-1, :, :3] * 255).astype(np.uint8)
    write_png(output, rgb, PNG_BITS)
    print(f"[pictures] wrote {output} ({output.stat().st_size // 1024} KB)", flush=True)


def write_png(path: Path, rgb: np.ndarray, bits: int = 8) -> None:
    """Write an (h, w, 3) uint8 image as PNG, keeping ``bits`` bits per channel (smaller file)."""
    if bits < 8:
        drop = 8 - bits
        rgb = ((rgb >> drop) << drop) | (1 << (drop - 1))
    height, width, _ = rgb.shape
    rows = rgb.reshape(height, -1).astype(np.int16)
    up = np.vstack([rows[:1], (rows[1:] - rows[:-1]) % 256]).astype(np.uint8)  # PNG filter "Up"
    raw = b"".join((b"\x02" if y else b"\x00") + up[y].tobytes() for y in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 9))
        + chunk(b"IEND", b"")
    )


def load_shared(relative: str) -> dict[str, np.ndarray]:
    """Arrays of a shared data set (read-only, never copied into the repository)."""
    with np.load(SHARED_DATA / relative) as data:
        return {key: data[key] for key in data.files}


def solve(source, target, sizes, indices, deformed) -> np.ndarray:
    """The solver's result for the target: stretch transfer with its default options."""
    from solver import Polygons, Transfer

    result = Transfer(source, target, Polygons(sizes, indices)).solve(deformed)
    print(f"[pictures]   transfer: {result.info.seconds.get('total', 0):.1f} s", flush=True)
    return result.positions


def picture_makehuman(folder: Path) -> Path:
    """MakeHuman: body 0 posed ('wave', by skinning) transferred onto body 2."""
    data = load_shared("makehuman/makehuman_dev.npz")
    sizes, indices = data["poly_sizes"], data["poly_indices"]
    pose = list(data["pose_names"]).index("wave")
    source, target = data["rest"][0], data["rest"][2]
    deformed = data["posed"][0, pose]
    result = solve(source, target, sizes, indices, deformed)
    panels = [
        Panel("source", source, SOURCE_COLOUR),
        Panel("source posed", deformed, DEFORMED_COLOUR),
        Panel("target", target, TARGET_COLOUR),
        Panel("result", result, RESULT_COLOUR),
        Panel("reference (skinned)", data["posed"][2, pose], REFERENCE_COLOUR),
    ]
    return render_side_by_side(panels, sizes, indices, folder / "makehuman_pose.png")


def picture_ict_face(folder: Path) -> Path:
    """ICT-FaceKit: subject A's 'jawOpen' transferred onto subject B."""
    data = load_shared("ict_facekit/ict_family.npz")
    sizes, indices = data["poly_sizes"], data["poly_indices"]
    expression = list(data["expr_names"]).index("jawOpen")
    source, target = data["subjects"][0], data["subjects"][1]
    deformed = source + data["expr_deltas"][expression]
    result = solve(source, target, sizes, indices, deformed)
    panels = [
        Panel("source", source, SOURCE_COLOUR),
        Panel("source jawOpen", deformed, DEFORMED_COLOUR),
        Panel("target", target, TARGET_COLOUR),
        Panel("result", result, RESULT_COLOUR),
        Panel("reference (face model)", data["gt_subject_expr"][1, expression], REFERENCE_COLOUR),
    ]
    output = render_side_by_side(panels, sizes, indices, folder / "ict_face_expression.png")
    shutil.copyfile(
        SHARED_DATA / "ict_facekit" / "LICENSE.ICT-FaceKit.txt",
        folder / "LICENSE.ICT-FaceKit.txt",
    )
    return output


def picture_crosspose(folder: Path) -> Path:
    """A target standing in another rest pose (T-pose) gets the source's bent elbow: the
    stretch transfer in the target's own frames beside Sumner and Popovic's in world axes."""
    from procedural_meshes import TransferCase

    from solver import Polygons, Transfer

    data = load_shared("makehuman/makehuman_crosspose_dev.npz")
    sizes, indices = data["poly_sizes"], data["poly_indices"]
    index = list(data["pose_names"]).index("asian_female t_pose+left_elbow_bent")
    source, deformed, target, reference = (
        data[f"pose_{key}"][index].astype(np.float64) for key in ("S", "Sd", "T", "GT")
    )
    case = TransferCase("", source, deformed, target, reference, Polygons(sizes, indices))
    transfer = Transfer(source, target, case.faces)
    ours = transfer.solve(deformed).positions
    plain = transfer.solve(deformed, method="deformation_gradient").positions
    # Seen from the front left, where the forearm, bent forwards, is not end-on.
    angle = math.radians(-35.0)
    turn = np.array(
        [
            [math.cos(angle), 0.0, math.sin(angle)],
            [0.0, 1.0, 0.0],
            [-math.sin(angle), 0.0, math.cos(angle)],
        ]
    )
    panels = [
        Panel(title, positions @ turn.T, colour)
        for title, positions, colour in (
            ("source", source, SOURCE_COLOUR),
            ("source, elbow bent", deformed, DEFORMED_COLOUR),
            ("target (T-pose)", target, TARGET_COLOUR),
            (f"stretch: rel {case.relative_error(ours):.3f}", ours, RESULT_COLOUR),
            (f"gradient: rel {case.relative_error(plain):.2f}", plain, SOURCE_COLOUR),
            ("reference", reference, REFERENCE_COLOUR),
        )
    ]
    return render_side_by_side(panels, sizes, indices, folder / "makehuman_crosspose.png", 1400)


def picture_other_topology(folder: Path) -> Path:
    """MakeHuman's base mesh waving, onto a proxy of its own mesh fitted to another body: ours
    beside Blender's Surface Deform route (bench/other_topology_targets.py runs both)."""
    import other_topology_targets as routes

    from solver import Polygons, Transfer

    data = load_shared("makehuman/makehuman_difftopo_dev.npz")
    group = "female_generic"
    wave = [str(name) for name in data["deform_names"]].index("wave")
    source, deformed = data["S"].astype(np.float64), data["Sd"][wave].astype(np.float64)
    target = data[f"{group}_T"].astype(np.float64)
    reference = data[f"{group}_GT"][wave].astype(np.float64)
    base = (data["base_poly_sizes"], data["base_poly_indices"])
    proxy = (data[f"{group}_poly_sizes"], data[f"{group}_poly_indices"])
    ours = (
        Transfer(source, target, Polygons(*base), target_faces=Polygons(*proxy))
        .solve(deformed)
        .positions
    )
    blender = routes.Blender()
    proxy_polygons = routes.polygons_of(*proxy)
    wrapped = blender.shrinkwrapped(source, routes.polygons_of(*base), target, proxy_polygons)
    triangles = data["base_faces_tri"].tolist()
    offsets = [deformed - source]
    (wrapped_bind,) = blender.surface_deform(wrapped, offsets, triangles, target, proxy_polygons)
    fitted = routes.fit_onto(source, data["base_faces_tri"], target, data[f"{group}_faces_tri"])
    (fitted_bind,) = blender.surface_deform(fitted, offsets, triangles, target, proxy_polygons)

    def error(result: np.ndarray) -> str:
        return f"{routes.rel(result, reference, target, expression=False):.3f}"

    panels = [
        Panel("source (base mesh)", source, SOURCE_COLOUR),
        Panel("source waving", deformed, DEFORMED_COLOUR),
        Panel("target (own mesh)", target, TARGET_COLOUR, proxy),
        Panel(f"ours: rel {error(ours)}", ours, RESULT_COLOUR, proxy),
        Panel(f"Shrinkwrap, SD: {error(wrapped_bind)}", wrapped_bind, SOURCE_COLOUR, proxy),
        Panel(f"our fit, SD: {error(fitted_bind)}", fitted_bind, SOURCE_COLOUR, proxy),
        Panel("reference", reference, REFERENCE_COLOUR, proxy),
    ]
    output = folder / "makehuman_other_topology.png"
    return render_side_by_side(panels, *base, output, 1600, framed_by=0.5)


def picture_demo(folder: Path) -> Path | None:
    """Run scripts/run_demo.py into a temporary folder and keep the picture it renders."""
    demo = ROOT / "scripts" / "run_demo.py"
    if not demo.exists():
        print("[pictures] scripts/run_demo.py is not there yet: no demo picture", flush=True)
        return None
    with tempfile.TemporaryDirectory(prefix="st-demo-") as scratch:
        environment = dict(os.environ, BLENDER_USER_RESOURCES=str(Path(scratch) / "user"))
        output = Path(scratch) / "out"
        subprocess.run(
            [sys.executable, str(demo), "--output", str(output)], check=True, env=environment
        )
        rendered = output / "demo.png"
        if not rendered.exists():
            raise RuntimeError(f"scripts/run_demo.py rendered no {rendered}")
        target = folder / "demo.png"
        save_small_png(rendered, target)
    return target


# --- the panel diagram ------------------------------------------------------------------------


@dataclass
class Item:
    """One recorded layout call: a label, a property, a button, or a nested layout.

    ``kind``: label, prop, operator, separator, list, row, column, box or header. For a prop,
    ``widget`` says how Blender draws it: field, checkbox, slider or segments (an expanded enum,
    whose choices are in ``choices``).
    """

    kind: str
    text: str = ""
    value: str = ""
    widget: str = "field"
    choices: list[str] = field(default_factory=list)
    children: list[Item] = field(default_factory=list)


class RecordingLayout:
    """Stands in for ``bpy.types.UILayout``: records what a panel's ``draw`` asks for.

    Layout flags (``use_property_split``, ``scale_y``, ``alert``...) are accepted and ignored.
    """

    def __init__(self, item: Item | None = None) -> None:
        object.__setattr__(self, "item", item or Item("column"))

    def _add(self, item: Item) -> Item:
        self.item.children.append(item)
        return item

    def _nested(self, kind: str, heading: str = "") -> RecordingLayout:
        return RecordingLayout(self._add(Item(kind, text=heading)))

    def row(self, *, heading: str = "", **_options) -> RecordingLayout:
        return self._nested("row", heading)

    def column(self, *, heading: str = "", **_options) -> RecordingLayout:
        return self._nested("column", heading)

    def box(self) -> RecordingLayout:
        return self._nested("box")

    def split(self, **_options) -> RecordingLayout:
        return self._nested("row")

    def grid_flow(self, **_options) -> RecordingLayout:
        return self._nested("column")

    def column_flow(self, **_options) -> RecordingLayout:
        return self._nested("column")

    def label(self, *, text: str = "", **_options) -> None:
        self._add(Item("label", text=text))

    def separator(self, **_options) -> None:
        self._add(Item("separator"))

    def prop(
        self,
        data,
        property_name: str,
        *,
        text: str | None = None,
        expand: bool = False,
        slider: bool = False,
        **_options,
    ) -> None:
        rna = rna_property(data, property_name)
        label = text if text is not None else (rna.name if rna is not None else property_name)
        item = Item("prop", text=label, value=value_text(data, property_name, rna))
        if rna is not None and rna.type == "BOOLEAN":
            item.widget = "checkbox"
        elif rna is not None and rna.type == "ENUM" and expand:
            item.widget = "segments"
            item.choices = [choice.name for choice in rna.enum_items]
        elif slider:
            item.widget = "slider"
        self._add(item)

    def prop_search(
        self, data, property_name: str, _search_data, _search_property, *, text=None, **_options
    ) -> None:
        self.prop(data, property_name, text=text)

    def operator(self, idname: str, *, text: str | None = None, **_options):
        self._add(Item("operator", text=operator_label(idname) if text is None else text))
        return type("OperatorProperties", (), {})()  # accepts any property assignment

    def menu(self, menu: str, *, text: str = "", **_options) -> None:
        self._add(Item("operator", text=text or menu))

    def template_list(
        self, list_type: str, _list_id, data, property_name: str, *_arguments, **_options
    ) -> None:
        """Each row drawn by the UIList's own ``draw_item``, into a box."""
        import_bpy()
        box = self._nested("box")
        list_class = getattr(importlib.import_module("bpy").types, list_type, None)
        items = list(getattr(data, property_name, []))
        if not items:
            box.label(text="(no transferred keys yet)")
        for index, entry in enumerate(items):
            row = box.row()
            if list_class is None:
                row.label(text=getattr(entry, "name", str(entry)))
                continue
            holder = type("ListDraw", (), {"layout_type": "DEFAULT"})()
            list_class.draw_item(holder, None, row, data, entry, 0, data, "", index)

    def __getattr__(self, name: str) -> Callable[..., RecordingLayout]:
        def record(*_arguments, **_options) -> RecordingLayout:
            return self._nested("column")

        return record

    def __setattr__(self, name: str, value) -> None:
        pass  # layout flags: nothing to draw


def rna_property(data, property_name: str):
    """The RNA definition of ``data.property_name``, or None."""
    try:
        return data.bl_rna.properties[property_name]
    except (AttributeError, KeyError):
        return None


def value_text(data, property_name: str, rna) -> str:
    """A property's current value as the panel shows it (an enum by its label)."""
    value = getattr(data, property_name, None)
    if rna is not None and rna.type == "ENUM" and isinstance(value, str):
        items = {choice.identifier: choice.name for choice in rna.enum_items}
        return items.get(value, value)
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:.2f}"
    if value is None:
        return ""
    if hasattr(value, "name"):
        return str(value.name)
    return str(value)


def operator_label(idname: str) -> str:
    """The label of a registered operator, from its RNA, else the idname."""
    bpy = import_bpy()
    module, _, name = idname.partition(".")
    try:
        return getattr(getattr(bpy.ops, module), name).get_rna_type().name or idname
    except (AttributeError, KeyError):
        return idname


def flatten(item: Item, depth: int = 0) -> list[tuple[int, Item]]:
    """The recorded tree as drawable lines: a row of plain widgets shares one line."""
    lines: list[tuple[int, Item]] = []
    for child in item.children:
        if child.kind in ("row", "column", "box", "header"):
            plain = all(not grandchild.children for grandchild in child.children)
            if child.kind == "row" and plain and child.children:
                lines.append((depth, child))
                continue
            if child.text:
                lines.append(
                    (depth, Item("header" if child.kind == "header" else "label", child.text))
                )
            lines.extend(flatten(child, depth + (1 if child.kind == "box" else 0)))
        else:
            lines.append((depth, child))
    return lines


SVG_WIDTH = 420
SVG_LINE = 26


def draw_svg(root: Item, caption: list[str]) -> str:
    """An SVG of the recorded panels, in the colours of Blender's default dark theme."""
    lines = flatten(root)
    height = 12 + SVG_LINE * len(lines) + 16 * len(caption) + 8
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{SVG_WIDTH}" height="{height}" '
        f'font-family="DejaVu Sans, Arial, sans-serif" font-size="12">',
        f'<rect width="{SVG_WIDTH}" height="{height}" fill="#303030"/>',
    ]
    y = 6
    for depth, item in lines:
        x = 10 + 10 * depth
        inner = SVG_WIDTH - x - 10
        if item.kind == "header":
            parts.append(
                f'<rect x="4" y="{y}" width="{SVG_WIDTH - 8}" height="{SVG_LINE - 3}" rx="4" '
                f'fill="#3d3d3d"/><text x="12" y="{y + 16}" fill="#e6e6e6" '
                f'font-weight="bold">▾ {html.escape(item.text)}</text>'
            )
        else:
            cells = item.children if item.kind == "row" else [item]
            cell_width = inner / len(cells)
            for index, cell in enumerate(cells):
                parts.extend(svg_widget(cell, x + index * cell_width, y, cell_width - 3))
        y += SVG_LINE
    for index, caption_line in enumerate(caption):
        parts.append(
            f'<text x="8" y="{y + 14 + 16 * index}" fill="#9a9a9a" font-size="11">'
            f"{html.escape(caption_line)}</text>"
        )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def svg_widget(item: Item, x: float, y: float, width: float) -> list[str]:
    """One widget of a line: label, button, property field, checkbox, slider or segments."""
    height = SVG_LINE - 5
    base = y + 15
    text = html.escape(item.text)

    def box(bx: float, bw: float, fill: str) -> str:
        return (
            f'<rect x="{bx:.0f}" y="{y:.0f}" width="{max(bw, 1):.0f}" height="{height}" rx="4" '
            f'fill="{fill}"/>'
        )

    def words(tx: float, content: str, fill: str = "#c8c8c8", anchor: str = "start") -> str:
        return (
            f'<text x="{tx:.0f}" y="{base:.0f}" fill="{fill}" text-anchor="{anchor}">'
            f"{content}</text>"
        )

    if item.kind == "operator":
        return [box(x, width, "#585858"), words(x + width / 2, text, "#f0f0f0", "middle")]
    if item.kind == "separator":
        return []
    if item.kind != "prop":
        return [words(x, text)]
    value = html.escape(item.value)
    if item.widget == "checkbox":
        mark = "✓" if item.value == "on" else ""
        return [
            box(x + width * 0.42, 15, "#545454" if not mark else "#4772b3"),
            words(x + width * 0.42 + 3, mark, "#ffffff"),
            words(x + width * 0.42 + 22, text),
        ]
    label_width = width * 0.40 if text else 0
    parts = [words(x + label_width - 6, text, anchor="end")] if text else []
    field_x, field_width = x + label_width, width - label_width
    if item.widget == "segments":
        segment = field_width / max(len(item.choices), 1)
        for index, choice in enumerate(item.choices):
            chosen = choice == item.value
            parts.append(
                box(field_x + index * segment, segment - 2, "#4772b3" if chosen else "#545454")
            )
            parts.append(
                words(field_x + (index + 0.5) * segment, html.escape(choice), "#f0f0f0", "middle")
            )
        return parts
    parts.append(box(field_x, field_width, "#1d1d1d"))
    if item.widget == "slider":
        try:
            fraction = min(max(float(item.value) / 2.0, 0.0), 1.0)  # soft range 0..2
        except ValueError:
            fraction = 0.0
        parts.append(box(field_x, field_width * fraction, "#4772b3"))
        parts.append(words(field_x + field_width / 2, value, "#f0f0f0", "middle"))
    else:
        parts.append(words(field_x + 8, value, "#e6e6e6"))
    return parts


def example_scene_for_panel(bpy, api) -> None:
    """Suzanne with a shape key, a re-sculpted copy as target, one key already transferred."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.ops.mesh.primitive_monkey_add()
    head = bpy.context.object
    head.name = "Head"
    head.shape_key_add(name="Basis")
    smile = head.shape_key_add(name="Smile", from_mix=False)
    points = np.zeros(len(smile.data) * 3, dtype=np.float32)
    smile.data.foreach_get("co", points)
    points = points.reshape(-1, 3)
    points[:, 2] += 0.15 * np.clip(points[:, 0] ** 2 - points[:, 2], 0.0, None)
    smile.data.foreach_set("co", points.ravel())
    smile.value = 1.0
    new_head = bpy.data.objects.new("New Head", head.data.copy())
    new_head.shape_key_clear()
    new_head.scale = (1.3, 1.0, 0.9)
    bpy.context.scene.collection.objects.link(new_head)
    bpy.context.view_layer.objects.active = new_head
    api.transfer_shape_key(head, "Smile", new_head)
    settings = bpy.context.scene.stretch_transfer
    settings.source = head
    settings.deformed_mode = "SHAPE_KEY"
    settings.deformed_key = "Smile"
    settings.target = new_head


def picture_panel(folder: Path) -> Path | None:
    """Enable the extension from this folder, run its panels' draw, write panel.svg."""
    bpy = import_bpy()
    if not (ROOT / "__init__.py").exists():
        print("[pictures] the extension is not there yet (no __init__.py): no panel", flush=True)
        return None
    extension = extension_loader.enable(
        bpy,
        ROOT,
        repo_module="stretch_transfer_pictures",
        make_folder=lambda: temporary_folders.make("st-pictures-repo-"),
        default_set=True,
    )
    module_name = extension.__name__
    example_scene_for_panel(bpy, extension_loader.api_module(extension))
    panels = [
        cls
        for cls in bpy.types.Panel.__subclasses__()
        if cls.__module__.startswith(module_name) and getattr(cls, "bl_space_type", "") == "VIEW_3D"
    ]
    if not panels:
        print("[pictures] the extension registers no 3D-view panel yet: no panel picture")
        return None
    root = Item("column")
    for panel in panels:
        if getattr(panel, "bl_parent_id", ""):
            continue
        draw_panel_tree(bpy, panel, panels, RecordingLayout(root))
    caption = [
        "Drawn by scripts/make_pictures.py from the panels' own draw()",
        "in headless Blender: a diagram of the layout, not a screenshot.",
    ]
    output = folder / "panel.svg"
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(draw_svg(root, caption), encoding="utf-8")
    print(f"[pictures] wrote {output}", flush=True)
    return output


def draw_panel_tree(bpy, panel, panels: list, layout: RecordingLayout) -> None:
    """A panel's header and body, then its sub-panels (all open), in registration order."""
    layout._add(Item("header", text=panel.bl_label))
    body = layout._nested("column")
    holder = type("PanelDraw", (), {"layout": body, "bl_label": panel.bl_label})()
    panel.draw(holder, bpy.context)
    names = {panel.__name__, getattr(panel, "bl_idname", "")} - {""}
    for child in panels:
        if getattr(child, "bl_parent_id", "") in names:
            draw_panel_tree(bpy, child, panels, body._nested("box"))


PICTURE_MAKERS: dict[str, Callable[[Path], Path | None]] = {
    "makehuman": picture_makehuman,
    "crosspose": picture_crosspose,
    "other_topology": picture_other_topology,
    "ict": picture_ict_face,
    "demo": picture_demo,
    "panel": picture_panel,
}


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--only", choices=sorted(PICTURE_MAKERS), action="append")
    parser.add_argument("--output-dir", type=Path, default=PICTURES, help="default: docs/pictures")
    arguments = parser.parse_args(argv)
    shared = {"makehuman", "crosspose", "other_topology", "ict"}
    needs_shared = shared & set(arguments.only or PICTURE_MAKERS)
    if needs_shared and not SHARED_DATA.is_dir():
        print(f"[pictures] shared data not found at {SHARED_DATA}", file=sys.stderr)
        return 1
    arguments.output_dir.mkdir(parents=True, exist_ok=True)
    for name in arguments.only or PICTURE_MAKERS:
        print(f"[pictures] {name}", flush=True)
        PICTURE_MAKERS[name](arguments.output_dir)
    return 0


if __name__ == "__main__":
    # Skip Python's shutdown, where the bpy 4.2 module segfaults once a property with a Python
    # callback was registered (the extension's are); see scripts/run_pytest.py.
    temporary_folders.leave(main())
