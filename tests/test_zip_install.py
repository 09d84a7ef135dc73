# SPDX-License-Identifier: GPL-3.0-or-later
"""The built zip for this platform installs into a fresh Blender user folder and works there.

``make build`` writes ``build/stretch_transfer-<version>-<platform>.zip``. The test installs it the
way an artist does (``extensions.package_install_files``, as Get Extensions > Install from Disk
does), in a separate Python process whose path holds bpy and numpy but no SciPy: so SciPy can only
come from the wheel inside the zip, which Blender unpacks into ``extensions/.local``. The process
then runs a transfer on Suzanne through the installed extension's ``api.transfer_shape_key``,
and the installed ``batch.py`` runs one more in another such process.

Run as a script, this file is that process (``--probe ZIP``); it prints one JSON line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD_DIR = ROOT / "build"
EXTENSION_ID = "stretch_transfer"
REPO = "user_default"
RESULT_PREFIX = "ZIP-INSTALL-RESULT "


def _load_build_script():
    """scripts/build_extension.py as a module: its pin reader and list of development paths."""
    spec = importlib.util.spec_from_file_location(
        "build_extension", ROOT / "scripts" / "build_extension.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build_extension = _load_build_script()


def blender_platform() -> str:
    """This machine in Blender's platform names (linux-x64, macos-arm64, windows-x64...)."""
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = platform.machine().lower()
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(machine, machine)
    return f"{system}-{machine}"


def zip_for_this_platform() -> Path | None:
    """The zip ``make build`` wrote for this platform, or None."""
    suffix = blender_platform().replace("-", "_")
    found = sorted(BUILD_DIR.glob(f"{EXTENSION_ID}-*-{suffix}.zip"))
    return found[-1] if found else None


def site_packages_without_scipy(shadow: Path) -> Path:
    """A folder of links to everything this Python's site-packages hold, except SciPy."""
    shadow.mkdir(parents=True, exist_ok=True)
    for entry in sys.path:
        folder = Path(entry)
        if folder.name not in ("site-packages", "dist-packages") or not folder.is_dir():
            continue
        for item in folder.iterdir():
            link = shadow / item.name
            if item.name.lower().startswith("scipy") or link.exists():
                continue
            link.symlink_to(item, target_is_directory=item.is_dir())
    return shadow


# --- the probe: runs in the separate process -------------------------------------------------


def _edge_pairs(mesh) -> list[tuple[int, int]]:
    return [tuple(edge.vertices) for edge in mesh.edges]


def _stretch_ratio_errors(reference, deformed, rest, moved, pairs) -> tuple[float, float]:
    """Median |ratio / source ratio - 1| over edges, for ``moved`` and for the offset copy."""
    import numpy as np

    pairs = np.asarray(pairs)

    def lengths(positions):
        return np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)

    source_ratio = lengths(deformed) / lengths(reference)
    moved_error = np.abs(lengths(moved) / lengths(rest) / source_ratio - 1.0)
    offset_copy = rest + (deformed - reference)
    offset_error = np.abs(lengths(offset_copy) / lengths(rest) / source_ratio - 1.0)
    return float(np.median(moved_error)), float(np.median(offset_error))


def probe(zip_path: str) -> dict:
    """Install the zip, check where SciPy comes from, run one transfer; report what was seen."""
    import importlib

    report: dict = {}
    spec = importlib.util.find_spec("scipy")
    report["scipy_before_install"] = spec.origin if spec else None

    import bpy  # first: it puts Blender's own modules (addon_utils) on the path
    import numpy as np

    addon_utils = importlib.import_module("addon_utils")

    report["blender"] = bpy.app.version_string
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo=REPO, enable_on_install=True)
    module_name = f"bl_ext.{REPO}.{EXTENSION_ID}"
    report["module_loaded"] = module_name in sys.modules
    report["addon_enabled"] = bool(addon_utils.check(module_name)[1])
    report["operators"] = sorted(dir(bpy.ops.stretch_transfer))
    if not report["module_loaded"]:
        return report
    extension = sys.modules[module_name]
    report["extension_file"] = extension.__file__
    report["extensions_dir"] = bpy.utils.user_resource("EXTENSIONS")
    report["local_site_packages"] = bpy.utils.user_resource("EXTENSIONS", path=".local")

    import scipy

    report["scipy_file"] = scipy.__file__
    report["scipy_version"] = scipy.__version__

    # Suzanne; a target made wider, flatter and re-sculpted; the source twisted.
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.ops.mesh.primitive_monkey_add()
    source = bpy.context.object
    source.name = "Source"
    count = len(source.data.vertices)
    reference = np.zeros(count * 3, dtype=np.float32)
    source.data.vertices.foreach_get("co", reference)
    reference = reference.reshape(-1, 3).astype(np.float64)

    def copy_with(name: str, positions: np.ndarray):
        mesh = source.data.copy()
        mesh.vertices.foreach_set("co", positions.astype(np.float32).ravel())
        mesh.update()
        obj = bpy.data.objects.new(name, mesh)
        bpy.context.scene.collection.objects.link(obj)
        return obj

    x, y, z = reference.T
    angle = 0.8 * z
    twisted = np.stack(
        [x * np.cos(angle) - y * np.sin(angle), x * np.sin(angle) + y * np.cos(angle), z], 1
    )
    rest = reference * [1.4, 1.0, 0.8] + 0.05 * np.sin(5.0 * reference)
    deformed = copy_with("Source deformed", twisted)
    target = copy_with("Target", rest)

    api = importlib.import_module(f"{module_name}.api")
    result = api.transfer_shape_key(source, deformed, target)
    key = result.key
    report["key_name"] = key.name
    report["key_on_target"] = (
        target.data.shape_keys is not None and key.name in target.data.shape_keys.key_blocks
    )
    moved = np.zeros(count * 3, dtype=np.float32)
    key.data.foreach_get("co", moved)
    moved = moved.reshape(-1, 3).astype(np.float64)
    report["largest_move"] = float(np.abs(moved - rest).max())
    report["largest_source_move"] = float(np.abs(twisted - reference).max())
    report["stretch_error"], report["offset_copy_error"] = _stretch_ratio_errors(
        reference, twisted, rest, moved, _edge_pairs(source.data)
    )
    report["info"] = repr(result.info)[:2000]

    # The scene for the batch run of the test (the technical director's path).
    bpy.context.preferences.filepaths.save_version = 0
    scene = Path.cwd() / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene), check_existing=False)
    report["scene"] = str(scene)
    return report


# --- the test: runs under pytest --------------------------------------------------------------


def bundled_pins() -> dict[str, str]:
    """``requirements/bundle.txt`` as {name: version}."""
    return build_extension.read_pins(ROOT / "requirements" / "bundle.txt")


def built_zip():
    """This platform's zip, or skip (fail under CI, which builds the zips before testing)."""
    import pytest

    zip_path = zip_for_this_platform()
    if zip_path is None:
        message = f"no zip for {blender_platform()} in {BUILD_DIR}: run `make build` first"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return zip_path


def test_manifest_lists_one_bundled_wheel_per_platform():
    """The committed manifest's wheels are the pinned versions, one per declared platform."""
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text(encoding="utf-8"))
    pins = bundled_pins()
    wheels = manifest.get("wheels", [])
    assert len(wheels) == len(pins) * len(manifest["platforms"]), wheels
    for platform_name in manifest["platforms"]:
        for name, version in pins.items():
            prefix = f"./wheels/{platform_name}/{name}-{version}-cp311-cp311-"
            assert any(wheel.startswith(prefix) for wheel in wheels), (platform_name, wheels)


def test_zip_holds_the_add_on_and_its_wheel_but_no_development_files():
    """Inside: the package, the manifest, this platform's wheels only; no tests, no scripts."""
    zip_path = built_zip()
    with zipfile.ZipFile(zip_path) as archive:
        names = [name for name in archive.namelist() if not name.endswith("/")]
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode("utf-8"))
    assert {
        "__init__.py",
        "api.py",
        "batch.py",
        "command_line/extension_loader.py",
        "LICENSE",
    } <= set(names)
    # The procedural test meshes live in bench/, not in the solver package that ships.
    assert "solver/stretch_transfer.py" in names and "solver/procedural_meshes.py" not in names
    wheels = sorted(name for name in names if name.endswith(".whl"))
    assert wheels == sorted(w.removeprefix("./") for w in manifest["build"]["generated"]["wheels"])
    assert wheels and all(f"/{blender_platform()}/" in wheel for wheel in wheels), wheels
    unwanted = [
        name
        for name in names
        if name.split("/", 1)[0] in build_extension.DEVELOPMENT_PATHS
        or any(part.startswith(".") or part == "__pycache__" for part in name.split("/"))
        or name.endswith(build_extension.DEVELOPMENT_SUFFIXES)
    ]
    assert not unwanted, unwanted


def test_zip_installs_with_bundled_scipy_and_transfers(tmp_path):
    """Install the zip in a fresh user folder; SciPy comes from its wheel; a transfer works."""
    import pytest

    zip_path = built_zip()
    if importlib.util.find_spec("bpy") is None:
        pytest.skip("the bpy module is not installed (make test sets it up)")

    shadow = site_packages_without_scipy(tmp_path / "site-packages")
    environment = {key: value for key, value in os.environ.items() if not key.startswith("PYTHON")}
    environment.update(
        PYTHONPATH=str(shadow),
        PYTHONNOUSERSITE="1",
        BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"),
        TMPDIR=str(tmp_path),  # the driver leaves with os._exit: Blender's session folder too
    )

    def run_without_venv_scipy(*arguments: str) -> subprocess.CompletedProcess:
        # -S: no site-packages of this venv (only the links, SciPy left out); -s: no user site.
        return subprocess.run(
            [sys.executable, "-S", "-s", *arguments],
            cwd=tmp_path,
            env=environment,
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )

    completed = run_without_venv_scipy(__file__, "--probe", str(zip_path))
    lines = [line for line in completed.stdout.splitlines() if line.startswith(RESULT_PREFIX)]
    assert completed.returncode == 0 and lines, (
        f"the install probe failed (exit {completed.returncode}):\n"
        f"{completed.stdout[-4000:]}\n{completed.stderr[-4000:]}"
    )
    report = json.loads(lines[-1][len(RESULT_PREFIX) :])

    assert report["scipy_before_install"] is None, "SciPy was importable before the install"
    assert report["module_loaded"] and report["addon_enabled"], report
    assert report["operators"], "the extension registered no stretch_transfer operator"
    extensions_dir = Path(report["extensions_dir"]).resolve()
    assert Path(report["extension_file"]).resolve().is_relative_to(extensions_dir / REPO)
    local = Path(report["local_site_packages"]).resolve()
    assert Path(report["scipy_file"]).resolve().is_relative_to(local), report["scipy_file"]
    assert report["scipy_version"] == bundled_pins()["scipy"]

    assert report["key_on_target"], report
    assert report["largest_move"] > 0.1 * report["largest_source_move"], report
    # The method's point: the target's edges stretch as the source's did, clearly closer than
    # copying vertex offsets does.
    assert report["stretch_error"] < report["offset_copy_error"], report

    # The installed batch.py, in a new process, on the scene the probe saved.
    batch = extensions_dir / REPO / EXTENSION_ID / "batch.py"
    output, batch_report = tmp_path / "batch.blend", tmp_path / "batch.json"
    completed = run_without_venv_scipy(
        str(batch),
        report["scene"],
        "--source=Source",
        "--target=Target",
        "--deformed=Source deformed",
        "--name=From batch",
        f"--output={output}",
        f"--report={batch_report}",
    )
    assert completed.returncode == 0, completed.stdout[-3000:] + completed.stderr[-3000:]
    written = json.loads(batch_report.read_text(encoding="utf-8"))
    assert written["status"] == "ok" and output.exists(), written
    keys = [key for target in written["targets"] for key in target["keys"]]
    assert [key["name"] for key in keys] == ["From batch"] and keys[0]["converged"], written


def main() -> None:
    """``--probe ZIP``: the separate process of the test."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--probe", required=True, metavar="ZIP")
    arguments = parser.parse_args()
    report = probe(arguments.probe)
    print(RESULT_PREFIX + json.dumps(report), flush=True)
    sys.stderr.flush()
    # Skip Python's shutdown: the bpy 4.2 module segfaults there once a property with a Python
    # callback has been registered (see scripts/run_pytest.py). The report is out already.
    os._exit(0)


if __name__ == "__main__":
    main()
