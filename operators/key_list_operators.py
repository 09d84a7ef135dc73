# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators on the panel's list of transferred keys: Solve Again and Bake In-betweens."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty, StringProperty

from .. import api
from .operator_feedback import poll_with_message, progress_display, run_reporting_errors


def listed_key_name(ob: bpy.types.Object) -> str | None:
    """The key of the active row in the panel's list of transferred keys."""
    records = ob.stretch_transfer_keys
    index = ob.stretch_transfer_active_key
    return records[index].name if 0 <= index < len(records) else None


class _OnListedKey:
    """Acts on ``key_name``, or the list's active row, of the panel's listed object."""

    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 (Blender reads a plain set)

    key_name: StringProperty(
        name="Key", description="Transferred key (empty: the active row of the list)"
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        ob = context.scene.stretch_transfer.listed_object(context)
        if ob is None:
            problem = "pick a target (or make a mesh the active object)"
        elif not api.transferred_keys(ob):
            problem = f"'{ob.name}' has no keys made by Stretch Transfer"
        else:
            problem = None
        return poll_with_message(cls, problem)

    def execute(self, context: bpy.types.Context) -> set[str]:
        ob = context.scene.stretch_transfer.listed_object(context)
        key_name = self.key_name or listed_key_name(ob)
        if key_name is None:
            self.report({"ERROR"}, "Pick a transferred key in the list")
            return {"CANCELLED"}
        return run_reporting_errors(self, lambda: self.work(context, ob, key_name))

    def work(self, context, ob: bpy.types.Object, key_name: str) -> str:
        raise NotImplementedError


class STRETCH_TRANSFER_OT_solve_again(_OnListedKey, bpy.types.Operator):
    """Solve the key again at its Ratio, from the source as it is now (after editing the
    source's key, the deformed object or the target)"""

    bl_idname = "stretch_transfer.solve_again"
    bl_label = "Solve Again"

    def work(self, context, ob: bpy.types.Object, key_name: str) -> str:
        record = ob.stretch_transfer_keys[key_name]
        outcome = api.set_ratio(ob, key_name, record.ratio)
        for warning in outcome.warnings:
            self.report({"WARNING"}, warning)
        return (
            f"Solved '{key_name}' on '{ob.name}' at ratio {record.ratio:.2f} "
            f"(still moving {outcome.info.remaining_move:.0e} of the mesh's size)"
        )


class STRETCH_TRANSFER_OT_bake_inbetweens(_OnListedKey, bpy.types.Operator):
    """Solve a few ratios of the key and store them as in-between keys driven by the key's
    value, so its nonlinear path plays back without the add-on"""

    bl_idname = "stretch_transfer.bake_inbetweens"
    bl_label = "Bake In-betweens"

    count: IntProperty(
        name="In-betweens",
        description="How many in-betweens between value 0 and 1 (more up to the slider's max)",
        default=3,
        min=1,
        max=9,
    )

    def work(self, context, ob: bpy.types.Object, key_name: str) -> str:
        with progress_display(context, 1) as update:
            baked = api.bake_inbetweens(
                ob,
                key_name,
                self.count,
                progress=lambda done, total, what: update(0, done / max(total, 1), what),
            )
        return f"Baked {len(baked)} in-betweens of '{key_name}' on '{ob.name}'"


classes = (STRETCH_TRANSFER_OT_solve_again, STRETCH_TRANSFER_OT_bake_inbetweens)
