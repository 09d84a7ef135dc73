# SPDX-License-Identifier: GPL-3.0-or-later
"""Stretch Transfer: move a deformation from one mesh onto another with the same topology.

The extension's entry point. Data flows one way, each layer importing only those below it:
``ui/`` (the sidebar panel) -> ``operators/`` (operators and the panel's settings) -> ``api.py``
(the scripting API) -> ``blender_data/`` (Blender data to arrays and back, keys, caches,
records) -> ``solver/`` (the numerical core, NumPy and SciPy only, no bpy).

Each module lists its classes in a ``classes`` tuple; they are registered module by module in
order and unregistered in reverse, with the properties they attach to Blender's types.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import api
from .blender_data import ratio_slider_worker, record_properties
from .command_line import program
from .operators import (
    animation_operators,
    extension_preferences,
    key_list_operators,
    transfer_operators,
    transfer_settings,
)
from .ui import sidebar_panel

_modules = (
    extension_preferences,
    record_properties,
    transfer_settings,
    transfer_operators,
    key_list_operators,
    animation_operators,
    sidebar_panel,
)


@persistent
def _forget_solver_setups(*_args) -> None:
    """A newly loaded file has other meshes: drop the cached solver setups and queued solves."""
    api.clear_cache()
    ratio_slider_worker.clear()


_command = None  # the handle of the ``stretch_transfer`` command-line command


def register() -> None:
    global _command
    for module in _modules:
        for cls in module.classes:
            bpy.utils.register_class(cls)
        register_properties = getattr(module, "register_properties", None)
        if register_properties is not None:
            register_properties()
    bpy.app.handlers.load_post.append(_forget_solver_setups)
    # ``blender --command stretch_transfer ARGS`` runs batch.py with ARGS in this Blender, so a
    # render farm's workers need not know where the extension is installed (Blender 4.2+).
    _command = bpy.utils.register_cli_command("stretch_transfer", program.command)


def unregister() -> None:
    global _command
    if _command is not None:
        bpy.utils.unregister_cli_command(_command)
        _command = None
    if _forget_solver_setups in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_forget_solver_setups)
    for module in reversed(_modules):
        unregister_properties = getattr(module, "unregister_properties", None)
        if unregister_properties is not None:
            unregister_properties()
        for cls in reversed(module.classes):
            bpy.utils.unregister_class(cls)
    _forget_solver_setups()
