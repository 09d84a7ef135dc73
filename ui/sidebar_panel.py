# SPDX-License-Identifier: GPL-3.0-or-later
"""The "Stretch Transfer" tab of the 3D View sidebar: pickers, options, transferred keys.

Everything is reachable with the mouse: object pickers that only offer meshes, a drop-down of
the source's shape keys and of the target's vertex groups, and one Ratio slider per key.
"""

from __future__ import annotations

import bpy

from ..operators.animation_operators import STRETCH_TRANSFER_OT_transfer_animation
from ..operators.key_list_operators import (
    STRETCH_TRANSFER_OT_bake_inbetweens,
    STRETCH_TRANSFER_OT_solve_again,
    listed_key_name,
)
from ..operators.transfer_operators import (
    STRETCH_TRANSFER_OT_transfer,
    STRETCH_TRANSFER_OT_transfer_all,
)

_RATIO_APPLIED = 1e-6


class STRETCH_TRANSFER_UL_transferred_keys(bpy.types.UIList):
    """One row per transferred key: name, Blender's value, and the Ratio slider."""

    def draw_item(
        self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0
    ) -> None:
        keys = data.data.shape_keys
        key = None if keys is None else keys.key_blocks.get(item.name)
        if key is None:
            row = layout.row()
            row.alert = True
            row.label(text=f"{item.name} (key removed)", icon="ERROR")
            return
        if self.layout_type == "GRID":
            layout.label(text="", icon="SHAPEKEY_DATA")
            return
        row = layout.row(align=True)
        status_icon = "SHAPEKEY_DATA"
        if item.status:
            status_icon = "ERROR"
        elif abs(item.ratio - item.applied_ratio) > _RATIO_APPLIED:
            status_icon = "TIME"  # a re-solve is pending or failed
        row.label(text=item.name, icon=status_icon)
        row.prop(key, "value", text="")
        row.prop(item, "ratio", text="Ratio", slider=True)


class _SidebarTab:
    """Where the panels live: the 3D View's sidebar (N), tab "Stretch Transfer"."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Stretch Transfer"


class VIEW3D_PT_stretch_transfer(_SidebarTab, bpy.types.Panel):
    """Source, deformed source, target and the two transfer buttons."""

    bl_label = "Stretch Transfer"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.stretch_transfer
        source = settings.source

        layout.prop(settings, "source")
        layout.row().prop(settings, "deformed_mode", expand=True)
        if settings.deformed_mode == "OBJECT":
            layout.prop(settings, "deformed_object", text="Deformed")
        elif settings.deformed_mode == "SHAPE_KEY":
            keys = source.data.shape_keys if source is not None else None
            if keys is not None:
                layout.prop_search(settings, "deformed_key", keys, "key_blocks", text="Shape Key")
            else:
                layout.label(text="The source has no shape keys", icon="INFO")
        else:
            frame = context.scene.frame_current
            what = f"'{source.name}'" if source is not None else "The source"
            layout.label(text=f"{what} as shown at frame {frame}", icon="MODIFIER")

        layout.prop(settings, "target")
        if settings.target is None and not settings.to_selected:
            active = settings.listed_object(context)
            hint = f"Active object: {active.name}" if active is not None else "No active mesh"
            layout.label(text=hint, icon="OBJECT_DATA")
        layout.prop(settings, "to_selected")

        column = layout.column(align=True)
        column.scale_y = 1.3
        column.operator(STRETCH_TRANSFER_OT_transfer.bl_idname, icon="SHAPEKEY_DATA")
        row = layout.row(align=True)
        row.operator(STRETCH_TRANSFER_OT_transfer_all.bl_idname, icon="DUPLICATE")
        layout.prop(settings, "key_filter", icon="FILTER")
        if settings.deformed_mode == "EVALUATED":  # an animation is the evaluated source, framed
            layout.operator(
                STRETCH_TRANSFER_OT_transfer_animation.bl_idname, icon="RENDER_ANIMATION"
            )


class VIEW3D_PT_stretch_transfer_options(_SidebarTab, bpy.types.Panel):
    """How to transfer: ratio, method, quality, what to hold, which springs."""

    bl_label = "Options"
    bl_parent_id = "VIEW3D_PT_stretch_transfer"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.stretch_transfer
        target = settings.listed_object(context)

        layout.prop(settings, "ratio", slider=True)
        layout.prop(settings, "method")
        layout.prop(settings, "quality")
        layout.prop(settings, "keep_static")
        for group in ("pin_group", "mask_group"):
            if target is not None:
                layout.prop_search(settings, group, target, "vertex_groups", icon="GROUP_VERTEX")
            else:
                layout.prop(settings, group, icon="GROUP_VERTEX")
        column = layout.column(heading="Springs")
        column.prop(settings, "bending")
        column.prop(settings, "internal")
        layout.prop(settings, "key_name")
        layout.prop(settings, "replace")
        layout.prop(settings, "accept_unconverged")
        layout.prop(settings, "other_topology")
        note = settings.topology_note(context)
        if note:
            layout.label(text=note, icon="MOD_MESHDEFORM")


class VIEW3D_PT_stretch_transfer_keys(_SidebarTab, bpy.types.Panel):
    """The target's transferred keys, each with its Ratio slider; Bake In-betweens."""

    bl_label = "Transferred Keys"
    bl_parent_id = "VIEW3D_PT_stretch_transfer"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        ob = context.scene.stretch_transfer.listed_object(context)
        if ob is None:
            layout.label(text="Pick a target or make a mesh active", icon="INFO")
            return
        layout.template_list(
            STRETCH_TRANSFER_UL_transferred_keys.__name__,
            "",
            ob,
            "stretch_transfer_keys",
            ob,
            "stretch_transfer_active_key",
            rows=3,
        )
        key_name = listed_key_name(ob)
        if key_name is None:
            return
        record = ob.stretch_transfer_keys[key_name]
        box = layout.box()
        source = record.source.name if record.source is not None else "(source removed)"
        box.label(text=f"From '{source}', {record.method.replace('_', ' ')}, {record.quality}")
        if abs(record.ratio - record.applied_ratio) > _RATIO_APPLIED:
            box.label(
                text=f"Shape at ratio {record.applied_ratio:.2f}: solving, or move Ratio again",
                icon="TIME",
            )
        if record.status:
            for line in record.status.split("; "):
                box.label(text=line, icon="ERROR")
        if record.inbetweens:
            stale = abs(record.inbetween_ratio - record.applied_ratio) > _RATIO_APPLIED
            box.label(
                text=f"{len(record.inbetweens)} in-betweens"
                + (" (baked at another ratio: bake again)" if stale else ""),
                icon="ERROR" if stale else "IPO_LINEAR",
            )
        row = box.row(align=True)
        row.operator(
            STRETCH_TRANSFER_OT_solve_again.bl_idname, icon="FILE_REFRESH"
        ).key_name = key_name
        row.operator(
            STRETCH_TRANSFER_OT_bake_inbetweens.bl_idname, icon="IPO_EASE_IN_OUT"
        ).key_name = key_name


classes = (
    STRETCH_TRANSFER_UL_transferred_keys,
    VIEW3D_PT_stretch_transfer,
    VIEW3D_PT_stretch_transfer_options,
    VIEW3D_PT_stretch_transfer_keys,
)
