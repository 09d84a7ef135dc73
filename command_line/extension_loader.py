# SPDX-License-Identifier: GPL-3.0-or-later
"""Enable a Stretch Transfer folder (a checkout, or an installed copy) as a Blender extension.

The one way ``batch.py``, the demo, the picture script, the benchmarks and the tests get the
extension running in a Blender that has not enabled it: the bpy module started afresh (which
reads no user preferences), or Blender with a checkout that was never installed. Blender imports
extensions as ``bl_ext.<repository module>.<id>``, with relative imports inside, so a folder is
enabled through an extensions repository: the one it already sits in, or a temporary one made
for this session that links to it (the preferences are not saved).

This module needs nothing but the standard library until it is called with ``bpy``: the
command line imports it before any part of the extension is enabled.
"""

from __future__ import annotations

import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

# The extension's folder (the one holding blender_manifest.toml), above this package.
HERE = Path(__file__).resolve().parent.parent


def extension_id(folder: Path = HERE) -> str:
    """The extension's id from its manifest (the folder's name if there is none)."""
    manifest = folder / "blender_manifest.toml"
    if manifest.exists():
        with manifest.open("rb") as stream:
            return tomllib.load(stream).get("id", folder.name)
    return folder.name


def enabled_copies(ident: str) -> list[ModuleType]:
    """The enabled extensions with this id (their packages), whatever repository they are in."""
    return [
        module
        for name, module in list(sys.modules.items())
        if name.startswith("bl_ext.")
        and name.count(".") == 2
        and name.rsplit(".", 1)[1] == ident
        and hasattr(module, "register")
    ]


def enable(
    bpy: ModuleType,
    folder: Path = HERE,
    *,
    repo_module: str,
    make_folder: Callable[[], Path],
    reuse: str = "this folder",
    default_set: bool = False,
) -> ModuleType:
    """The extension package of ``folder``, enabled (its ``api`` module: :func:`api_module`).

    Parameters
    ----------
    bpy : module
    folder : Path
        The folder holding the extension's ``blender_manifest.toml`` (this one by default).
    repo_module : str
        The module name of the temporary repository, when one is needed.
    make_folder : callable
        Makes a new temporary folder for that repository and answers its path; the caller
        removes it at the end of the session (a script that leaves with ``os._exit`` must).
    reuse : {"this folder", "any", "none"}
        Which enabled copy to use instead of enabling ``folder``: only one enabled from
        ``folder`` itself, any enabled Stretch Transfer (two copies cannot be registered at
        once), or none (``folder`` is enabled under ``repo_module`` unless it already is).
    default_set : bool
        Also enable it in the preferences of this session (as an installed extension is).

    Raises
    ------
    RuntimeError
        When Blender did not enable it (its own messages say why).
    """
    folder = Path(folder).resolve()
    ident = extension_id(folder)
    copies = enabled_copies(ident)
    for module in copies:
        if reuse != "none" and Path(module.__file__).resolve().parent == folder:
            return module
    if reuse == "any" and copies:
        return copies[0]
    import addon_utils  # Blender's own module, on the path once bpy is imported

    names = [f"bl_ext.{repo_module}.{ident}"]
    for repo in bpy.context.preferences.extensions.repos:
        if repo.enabled and repo.directory and Path(repo.directory).resolve() == folder.parent:
            names.insert(0, f"bl_ext.{repo.module}.{folder.name}")
    for name in names[:-1]:  # the repository it sits in
        addon_utils.enable(name, default_set=default_set, handle_error=None)
        if name in sys.modules:
            return sys.modules[name]
    name = names[-1]
    if name not in sys.modules:
        repo_dir = make_folder()
        (repo_dir / ident).symlink_to(folder, target_is_directory=True)
        bpy.context.preferences.extensions.repos.new(
            name=f"Stretch Transfer ({repo_module})",
            module=repo_module,
            custom_directory=str(repo_dir),
        )
        addon_utils.enable(name, default_set=default_set, handle_error=None)
    if name not in sys.modules:
        raise RuntimeError(f"Blender did not enable the Stretch Transfer extension in {folder}")
    return sys.modules[name]


def api_module(extension: ModuleType) -> ModuleType:
    """The ``api`` module of an enabled extension package (its ``__init__`` imports it)."""
    return extension.api
