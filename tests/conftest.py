# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared fixtures: the repository root on sys.path, the shared data, and real Blender.

Blender tests use the ``bpy`` module from PyPI, headless. The extension is loaded from this
source folder through a temporary extensions repository (no zip), into a temporary user
folder, so nothing is written to ~/.config/blender.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
TEST_REPO_MODULE = "stretch_transfer_tests"

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(ROOT / "scripts") not in sys.path:  # scripts/run_pytest.py has it there already
    sys.path.insert(0, str(ROOT / "scripts"))
# bench/procedural_meshes.py (test meshes of any size) lives with the benchmarks, outside the
# shipped package; appended, so that no benchmark script's name can shadow another module.
if str(ROOT / "bench") not in sys.path:
    sys.path.append(str(ROOT / "bench"))
import temporary_folders  # noqa: E402

from command_line import extension_loader  # noqa: E402


def load_shared(relative: str) -> dict:
    """Arrays of a shared dataset, or skip the test with the reason when it is absent."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"shared data not found at {path} (../shared/data beside the checkout)")
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="session")
def makehuman() -> dict:
    return load_shared("makehuman/makehuman_dev.npz")


@pytest.fixture(scope="session")
def ict_face() -> dict:
    return load_shared("ict_facekit/ict_family.npz")


@pytest.fixture(scope="session", autouse=True)
def _release_base_temporary(tmp_path_factory):
    """Let later runs clean this run's base temporary folder up.

    pytest keeps the last three ``pytest-N`` folders and deletes older ones at the start of a
    run, but not one whose ``.lock`` is still there; it removes the lock at interpreter exit,
    which scripts/run_pytest.py skips (os._exit). Every run used to leave its folder behind for
    good, and they piled up in /tmp.
    """
    yield
    (tmp_path_factory.getbasetemp() / ".lock").unlink(missing_ok=True)


def pytest_collection_modifyitems(items):
    # tests/test_zip_install.py is also the install probe, run without site-packages: it cannot
    # import pytest at its top to mark its Blender test itself.
    for item in items:
        if item.name == "test_zip_installs_with_bundled_scipy_and_transfers":
            item.add_marker(pytest.mark.blender)
            item.add_marker(pytest.mark.slow)


def pytest_sessionfinish(session, exitstatus):
    # Blender unpacks the bundled SciPy wheels into the fresh user folder;
    # scripts/run_pytest.py leaves with os._exit, so nothing else would remove it.
    temporary_folders.remove_all()


def _import_bpy():
    """Import bpy once, with Blender's user folder in a temporary directory."""
    if "bpy" not in sys.modules:
        os.environ["BLENDER_USER_RESOURCES"] = str(temporary_folders.make("stretch-transfer-user-"))
    try:
        import bpy
    except ImportError:
        pytest.skip("the bpy module is not installed (make test sets it up)")
    return bpy


@pytest.fixture(scope="session")
def extension():
    """The extension's Python package, this source folder enabled in a temporary repository."""
    bpy = _import_bpy()
    extension = extension_loader.enable(
        bpy,
        ROOT,
        repo_module=TEST_REPO_MODULE,
        make_folder=lambda: temporary_folders.make("stretch-transfer-repo-"),
        reuse="none",
        default_set=True,
    )
    assert bpy.types.Scene.bl_rna is not None  # fails loudly if bpy is unusable
    return extension


@pytest.fixture(scope="session")
def bpy_module(extension):
    """The bpy module with this source folder enabled as the extension."""
    return sys.modules["bpy"]


@pytest.fixture
def bpy_clean(bpy_module):
    """bpy with an empty scene (preferences and enabled add-ons are kept)."""
    bpy_module.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy_module


# -- fixtures for the extension's tests (tests/test_extension_*.py, tests/test_api*.py) ----------


@pytest.fixture
def scenes(bpy_clean):
    """``tests/blender_scenes.py`` on an empty scene (imported late: it needs bpy)."""
    import blender_scenes

    return blender_scenes


@pytest.fixture
def api(extension):
    """The extension's scripting API module, as Blender imported it."""
    return extension_loader.api_module(extension)


@pytest.fixture(scope="session")
def makehuman_crosspose() -> dict:
    return load_shared("makehuman/makehuman_crosspose_dev.npz")
