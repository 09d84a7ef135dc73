# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension's preferences (Edit > Preferences > Add-ons > Stretch Transfer)."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from .. import api

PACKAGE = __package__.rsplit(".", 1)[0]  # the extension's own package, e.g. bl_ext.user_default.x


class STRETCH_TRANSFER_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    workers: IntProperty(
        name="Workers",
        min=0,
        max=256,
        default=0,
        description=(
            "How many solves run at once when many keys or targets are transferred: 0 uses "
            "every core, as far as the memory holds a worker each"
        ),
    )

    def draw(self, _context: bpy.types.Context) -> None:
        row = self.layout.row()
        row.prop(self, "workers")
        if self.workers == 0:
            cores = api.default_workers(1)
            row.label(text=f"Automatic: up to {cores} on this machine")


def workers(context: bpy.types.Context) -> int | None:
    """The preference's number of workers, or None for "every core the memory allows"."""
    addon = context.preferences.addons.get(PACKAGE)
    chosen = addon.preferences.workers if addon is not None and addon.preferences else 0
    return chosen or None


classes = (STRETCH_TRANSFER_AP_preferences,)
