# SPDX-License-Identifier: GPL-3.0-or-later
"""What each transferred key remembers on its target: how it was made, to solve it again.

Every key Stretch Transfer writes gets a record in ``target.stretch_transfer_keys`` (named like
the key; the property groups are in ``record_properties``): the source, the deformed source,
the options and the ratio it was solved with. This module reads and writes records as
:class:`KeyRecipe` objects; moving a record's Ratio slider re-solves its key
(``ratio_solving``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..transfer_option_table import TRANSFER_OPTIONS
from .errors import MissingInputError
from .options import TransferOptions

SNAPSHOT_PROPERTY = "deformed_snapshot"  # ID property: the evaluated source, world space


@dataclass
class KeyRecipe:
    """How a key is made: everything needed to solve it again."""

    source: bpy.types.Object
    deformed_mode: str  # "OBJECT", "SHAPE_KEY" or "EVALUATED"
    deformed_object: bpy.types.Object | None = None
    deformed_key: str = ""
    options: TransferOptions = field(default_factory=TransferOptions)
    frame: int = 0  # scene frame of an evaluated source
    snapshot: np.ndarray | None = None  # (n, 3) world positions of an evaluated source

    @property
    def ratio(self) -> float:
        return self.options.ratio

    def at_ratio(self, ratio: float) -> KeyRecipe:
        """The same recipe solved at another ratio."""
        return dataclasses.replace(self, options=dataclasses.replace(self.options, ratio=ratio))


# KeyRecipe fields and options stored under the same name on a record (its Ratio apart: the
# record has the slider's ``ratio`` and the key's ``applied_ratio``).
_RECIPE_FIELDS = ("deformed_mode", "deformed_object", "deformed_key", "frame")
_OPTION_FIELDS = tuple(option.name for option in TRANSFER_OPTIONS if option.recorded)

# -- the stored records -------------------------------------------------------------------------

_quiet = 0  # > 0 while the add-on itself sets a ratio: no re-solve then


@contextmanager
def quiet_ratio_updates() -> Iterator[None]:
    """Set ``record.ratio`` without triggering a re-solve."""
    global _quiet
    _quiet += 1
    try:
        yield
    finally:
        _quiet -= 1


def ratio_updates_are_quiet() -> bool:
    return _quiet > 0


def find_record(target: bpy.types.Object, key_name: str) -> bpy.types.PropertyGroup | None:
    return target.stretch_transfer_keys.get(key_name)


def store_recipe(
    target: bpy.types.Object,
    key_name: str,
    recipe: KeyRecipe,
    status: str = "",
    move_slider: bool = True,
) -> bpy.types.PropertyGroup:
    """Remember on ``target`` how its key ``key_name`` was made (at ``recipe.ratio``).

    ``move_slider=False`` leaves the Ratio slider where it is: the interactive slider writes
    a solve that may have finished after the artist dragged on.
    """
    _forget_removed_keys(target)
    record = find_record(target, key_name)
    created = record is None
    if created:
        record = target.stretch_transfer_keys.add()
        record.name = key_name
    record.source = recipe.source
    for name in _RECIPE_FIELDS:
        setattr(record, name, getattr(recipe, name))
    for name in _OPTION_FIELDS:
        value = getattr(recipe.options, name)
        setattr(record, name, "" if value is None else value)  # no pin group: ""
    if move_slider or created:
        with quiet_ratio_updates():
            record.ratio = recipe.ratio
    record.applied_ratio = recipe.ratio
    record.status = status
    if recipe.snapshot is not None:
        record[SNAPSHOT_PROPERTY] = np.ascontiguousarray(recipe.snapshot, np.float32).ravel()
    elif SNAPSHOT_PROPERTY in record:
        del record[SNAPSHOT_PROPERTY]
    return record


def load_recipe(record: bpy.types.PropertyGroup) -> KeyRecipe:
    """The recipe a record holds (at its ``applied_ratio``); raises if its source is gone."""
    if record.source is None:
        raise MissingInputError(
            f"The source of key '{record.name}' is gone; transfer the key again"
        )
    snapshot = None
    if record.deformed_mode == "EVALUATED":
        if SNAPSHOT_PROPERTY not in record:
            raise MissingInputError(
                f"Key '{record.name}' has no stored evaluated source; transfer it again"
            )
        snapshot = np.array(record[SNAPSHOT_PROPERTY], dtype=np.float64).reshape(-1, 3)
    options = {name: getattr(record, name) for name in _OPTION_FIELDS}
    return KeyRecipe(
        source=record.source,
        options=TransferOptions(ratio=record.applied_ratio, **options),
        snapshot=snapshot,
        **{name: getattr(record, name) for name in _RECIPE_FIELDS},
    )


def _forget_removed_keys(target: bpy.types.Object) -> None:
    """Drop records whose key no longer exists on the target."""
    keys = target.data.shape_keys
    names = set() if keys is None else set(keys.key_blocks.keys())
    records = target.stretch_transfer_keys
    for index in reversed(range(len(records))):
        if records[index].name not in names:
            records.remove(index)
