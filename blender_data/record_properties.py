# SPDX-License-Identifier: GPL-3.0-or-later
"""The records' property groups: ``Object.stretch_transfer_keys`` and each key's Ratio slider.

Moving a record's ``ratio`` re-solves the key from its previous answer and rewrites it (the
method's nonlinear interpolation, unlike the key's linear ``value``). When Blender runs with a
user interface, slider moves are solved in a worker thread (``ratio_slider_worker``), so a drag
never freezes the UI and moves made during a solve coalesce into the next one; in background
mode (timers never run there) the solve happens at once.
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..transfer_option_table import OPTIONS_BY_NAME, TRANSFER_OPTIONS
from . import key_records, ratio_slider_worker, ratio_solving
from .options import DEFORMED_MODE_ITEMS, METHOD_ITEMS, QUALITY_ITEMS, RATIO_LIMIT


def _ratio_changed(record: STRETCH_TRANSFER_PG_key_record, _context) -> None:
    if key_records.ratio_updates_are_quiet():
        return
    if bpy.app.background:
        ratio_solving.resolve_from_record(record.id_data, record.name)
    else:
        ratio_slider_worker.request(record.id_data, record.name)


def _poll_mesh(_self, ob: bpy.types.Object) -> bool:
    return ob.type == "MESH"


def ratio_property(description: str, update=None):
    """A Ratio property: the solver's limits, a slider from 0 to 2 (exaggeration above 1)."""
    return FloatProperty(
        name="Ratio",
        description=description,
        default=1.0,
        min=-RATIO_LIMIT,
        max=RATIO_LIMIT,
        soft_min=0.0,
        soft_max=2.0,
        step=5,
        precision=2,
        update=update,
    )


# The quality's tooltips are made from its presets' numbers; any other choice's are the table's.
_CHOICE_ITEMS = {"method": METHOD_ITEMS, "quality": QUALITY_ITEMS}


def option_property(name: str):
    """The property of the option ``name`` (transfer_option_table.py): its label, tooltip and
    default; a vertex group is a name, "" for none."""
    option = OPTIONS_BY_NAME[name]
    common = {"name": option.label, "description": option.description}
    if option.kind in ("flag", "switch"):
        return BoolProperty(default=option.default, **common)
    if option.kind == "choice":
        items = _CHOICE_ITEMS.get(name) or [
            (c.name, c.label, c.description) for c in option.choices
        ]
        return EnumProperty(items=items, default=option.default, **common)
    if option.kind == "number":
        return ratio_property(option.description) if name == "ratio" else FloatProperty(**common)
    return StringProperty(**common)


def option_properties(recorded_only: bool = False) -> dict:
    """Every option's property by its name (those a key records, with ``recorded_only``): a
    property group takes them with ``__annotations__.update(option_properties())``."""
    return {
        option.name: option_property(option.name)
        for option in TRANSFER_OPTIONS
        if option.recorded or not recorded_only
    }


class STRETCH_TRANSFER_PG_inbetween(bpy.types.PropertyGroup):
    """A baked in-between key (its name) and the key value it is centred on."""

    value: FloatProperty(name="Value", description="Key value at which this in-between is full")


class STRETCH_TRANSFER_PG_key_record(bpy.types.PropertyGroup):
    """How a transferred key was made (``name`` is the key's name on the target)."""

    source: PointerProperty(
        name="Source", type=bpy.types.Object, poll=_poll_mesh, description="Source reference"
    )
    deformed_mode: EnumProperty(name="Deformed", items=DEFORMED_MODE_ITEMS)
    deformed_object: PointerProperty(name="Deformed Object", type=bpy.types.Object, poll=_poll_mesh)
    deformed_key: StringProperty(name="Deformed Key")
    frame: IntProperty(name="Frame", description="Frame at which an evaluated source was read")
    __annotations__.update(option_properties(recorded_only=True))  # the options it was made with
    ratio: ratio_property(
        "Stretch ratio the key is solved at: 0 is the target, 1 the full transfer, "
        "above 1 exaggerates. Moving it re-solves the key (nonlinear, unlike Value)",
        update=_ratio_changed,
    )
    applied_ratio: FloatProperty(name="Applied Ratio", description="Ratio the key holds now")
    status: StringProperty(name="Status", description="What the last solve of this key reported")
    inbetweens: CollectionProperty(type=STRETCH_TRANSFER_PG_inbetween)
    inbetween_ratio: FloatProperty(name="In-between Ratio", description="Ratio at the last bake")


classes = (STRETCH_TRANSFER_PG_inbetween, STRETCH_TRANSFER_PG_key_record)


def register_properties() -> None:
    bpy.types.Object.stretch_transfer_keys = CollectionProperty(
        type=STRETCH_TRANSFER_PG_key_record, name="Transferred Keys"
    )
    bpy.types.Object.stretch_transfer_active_key = IntProperty(name="Active Transferred Key")


def unregister_properties() -> None:
    del bpy.types.Object.stretch_transfer_active_key
    del bpy.types.Object.stretch_transfer_keys
