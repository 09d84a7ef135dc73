# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's settings, stored on the scene (``scene.stretch_transfer``).

They say what to transfer (source, deformed source, target) and how (options, named as the
fields of ``api.TransferOptions``); the operators hand them to ``api.py``. The ``*_problem``
methods say, in a sentence, why a button cannot run yet (shown by the operators' ``poll``).
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, PointerProperty, StringProperty

from .. import api


def _poll_mesh(_self, ob: bpy.types.Object) -> bool:
    return ob.type == "MESH"


def _poll_other_mesh(self, ob: bpy.types.Object) -> bool:
    return ob.type == "MESH" and ob != self.source


class STRETCH_TRANSFER_PG_settings(bpy.types.PropertyGroup):
    """What the Stretch Transfer panel transfers, and how."""

    source: PointerProperty(
        name="Source",
        type=bpy.types.Object,
        poll=_poll_mesh,
        description="Source reference mesh: the undeformed shape the deformation starts from",
    )
    deformed_mode: EnumProperty(
        name="Source Deformed",
        items=api.DEFORMED_MODE_ITEMS,
        default="SHAPE_KEY",
        description="Where the deformed source comes from",
    )
    deformed_object: PointerProperty(
        name="Deformed Object",
        type=bpy.types.Object,
        poll=_poll_other_mesh,
        description="A mesh with the source's topology, deformed (used as it is shown)",
    )
    deformed_key: StringProperty(name="Shape Key", description="The source's shape key to transfer")
    target: PointerProperty(
        name="Target",
        type=bpy.types.Object,
        poll=_poll_other_mesh,
        description="Target mesh (the active object when left empty)",
    )
    to_selected: BoolProperty(
        name="All Selected Meshes",
        default=False,
        description=(
            "Transfer onto every selected mesh that matches the source (with Other Topology, "
            "onto every selected mesh)"
        ),
    )
    # The options (ratio, method, quality, ...): transfer_option_table.py's rows.
    __annotations__.update(api.option_properties())
    key_name: StringProperty(
        name="Key Name",
        description="Name of the new key (empty: named after the source key or object)",
    )
    key_filter: StringProperty(
        name="Only Keys",
        description="Transfer All: only source keys matching this pattern (e.g. mouth*)",
    )

    # -- what the buttons act on --------------------------------------------------------------

    def deformed_argument(self) -> bpy.types.Object | str | None:
        """The ``deformed`` argument of ``api.transfer_shape_key``."""
        if self.deformed_mode == "OBJECT":
            return self.deformed_object
        if self.deformed_mode == "SHAPE_KEY":
            return self.deformed_key
        return None

    def targets(self, context: bpy.types.Context) -> list[bpy.types.Object]:
        """The target, or with ``to_selected`` every selected mesh matching the source (with
        Other Topology, every selected mesh: each is bound to the source)."""
        if self.to_selected:
            n = len(self.source.data.vertices) if _is_mesh(self.source) else -1
            excluded = {self.source, self.deformed_object}
            return [
                ob
                for ob in context.selected_objects
                if _is_mesh(ob)
                and ob not in excluded
                and (self.other_topology or len(ob.data.vertices) == n)
            ]
        target = self.target
        if target is None:
            active = context.active_object
            if _is_mesh(active) and active != self.source:
                target = active
        return [] if target is None else [target]

    def listed_object(self, context: bpy.types.Context) -> bpy.types.Object | None:
        """The mesh whose transferred keys the panel lists: the target, else the active mesh."""
        ob = self.target or context.active_object
        return ob if _is_mesh(ob) else None

    def options(self) -> api.TransferOptions:
        """The transfer options these settings hold (the settings bear the options' names)."""
        return api.TransferOptions(
            **{name: getattr(self, name) for name in api.TransferOptions.names()}
        )

    def topology_note(self, context: bpy.types.Context) -> str | None:
        """What the panel says of a target of its own topology (with Other Topology on): that
        it is bound to the source from geometry, and by which landmark groups."""
        target = self.listed_object(context)
        source = self.source
        if not self.other_topology or not _is_mesh(source) or target in (None, source):
            return None
        # Counts only: a redraw must not read every polygon. Equal counts under other faces
        # get no note here; the transfer itself compares the faces.
        ours, theirs = source.data, target.data
        if (len(ours.vertices), len(ours.polygons), len(ours.loops)) == (
            len(theirs.vertices),
            len(theirs.polygons),
            len(theirs.loops),
        ):
            return None
        names = api.landmark_groups(source, target)
        held = ", ".join(names) if names else f"none (groups named '{api.LANDMARK_PREFIX}...')"
        return f"Own topology, bound from geometry. Landmarks: {held}"

    # -- why a button cannot run (cheap checks, for poll) ----------------------------------------

    def targets_problem(self, context: bpy.types.Context) -> str | None:
        targets = self.targets(context)
        if not targets and self.to_selected and _is_mesh(self.source):
            if self.other_topology:
                return "no mesh is selected besides the source"
            n = len(self.source.data.vertices)
            return f"no selected mesh has {n} vertices like the source"
        deformed = self.deformed_object if self.deformed_mode == "OBJECT" else None
        return api.transfer_problem(self.source, targets, deformed, self.other_topology)

    def transfer_problem(self, context: bpy.types.Context) -> str | None:
        """Why Transfer cannot run, or ``None``."""
        problem = self.targets_problem(context)
        if problem:
            return problem
        if self.deformed_mode == "OBJECT" and self.deformed_object is None:
            return "pick a deformed source"
        return api.transfer_problem(
            self.source, self.targets(context), self.deformed_argument(), self.other_topology
        )

    def transfer_all_problem(self, context: bpy.types.Context) -> str | None:
        """Why Transfer All Shape Keys cannot run, or ``None``."""
        problem = self.targets_problem(context)
        return problem or api.transfer_all_problem(
            self.source, self.targets(context), self.other_topology
        )


def _is_mesh(ob) -> bool:
    return ob is not None and ob.type == "MESH"


classes = (STRETCH_TRANSFER_PG_settings,)


def register_properties() -> None:
    bpy.types.Scene.stretch_transfer = PointerProperty(type=STRETCH_TRANSFER_PG_settings)


def unregister_properties() -> None:
    del bpy.types.Scene.stretch_transfer
