# SPDX-License-Identifier: GPL-3.0-or-later
"""How a transfer is made: the one options type, and the tables behind its choices.

:class:`TransferOptions` is made from the panel's settings, from ``batch.py``'s arguments, from
the API's keyword arguments or from a JSON dict (:meth:`TransferOptions.from_dict`), and
checks every value when it is made. The quality presets, the methods and their descriptions in
the panel are defined here once; ``solver_bridge`` alone turns options into the solver's
keyword arguments.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from ..solver import DEFAULT_TOLERANCE, MAX_RATIO, METHODS
from ..transfer_option_table import (
    OPTIONS_BY_NAME,
    TRANSFER_OPTIONS,
    TransferOption,
    tolerance_text,
)
from .errors import BadOptionError

RATIO_LIMIT = MAX_RATIO  # the solver's ratios: [-RATIO_LIMIT, RATIO_LIMIT]
assert OPTIONS_BY_NAME["ratio"].limit == RATIO_LIMIT


class QualityPreset(NamedTuple):
    """A Quality choice: the solver's stopping rule (it stops when no vertex would move further
    than ``tolerance`` times the mesh's size) and a cap on each stage's iterations."""

    label: str
    tolerance: float
    max_iterations: int

    @property
    def tolerance_text(self) -> str:
        """The tolerance as it is written: ``1e-4``, ``3e-6``."""
        return tolerance_text(self.tolerance)


# The quality presets: the option table's (transfer_option_table.py), "balanced" the solver's own.
QUALITY_PRESETS: dict[str, QualityPreset] = {
    choice.name: QualityPreset(choice.label, choice.tolerance, choice.max_iterations)
    for choice in OPTIONS_BY_NAME["quality"].choices
}
QUALITIES = tuple(QUALITY_PRESETS)
assert QUALITY_PRESETS["balanced"].tolerance == DEFAULT_TOLERANCE
TRANSFER_METHODS = METHODS
METHOD_ITEMS = tuple((c.name, c.label, c.description) for c in OPTIONS_BY_NAME["method"].choices)
assert tuple(item[0] for item in METHOD_ITEMS) == TRANSFER_METHODS


def quality_description(quality: str) -> str:
    """What a preset means, from the table: ``"Stops when no vertex would move more than 1e-4
    of the mesh's size; at most 300 iterations"``."""
    preset = QUALITY_PRESETS[quality]
    default = " (the solver's default)" if preset.tolerance == DEFAULT_TOLERANCE else ""
    return (
        f"Stops when no vertex would move more than {preset.tolerance_text} of the mesh's size; "
        f"at most {preset.max_iterations} iterations{default}"
    )


QUALITY_ITEMS = tuple(
    (name, preset.label, quality_description(name)) for name, preset in QUALITY_PRESETS.items()
)
DEFORMED_MODE_ITEMS = (
    ("OBJECT", "Object", "Another mesh object with the same topology, as it is shown"),
    ("SHAPE_KEY", "Shape Key", "One of the source's own shape keys"),
    ("EVALUATED", "Evaluated", "The source as evaluated now: modifiers, pose, shape-key mix"),
)


def check_ratio(ratio) -> float:
    """``ratio`` as a float within the solver's limits, or a :class:`BadOptionError`."""
    return _check_number(OPTIONS_BY_NAME["ratio"], ratio)


def _check_number(option: TransferOption, value: Any) -> float:
    """``value`` as a finite float, within ``[-limit, limit]`` if the option has a limit."""
    name, limit = option.name, option.limit
    if isinstance(value, bool | str) or not isinstance(value, int | float | np.number):
        raise BadOptionError(f"{name}: expected a number, got {value!r}")
    number = float(value)
    if not np.isfinite(number) or (limit is not None and abs(number) > limit):
        within = "" if limit is None else f" in [-{limit:g}, {limit:g}]"
        raise BadOptionError(f"{name}: expected a number{within}, got {number!r}")
    return number


def check_option(option: TransferOption, value: Any) -> Any:
    """``value`` as ``option`` holds it, or a :class:`BadOptionError` naming the option."""
    name, kind = option.name, option.kind
    if kind in ("flag", "switch"):
        if not isinstance(value, bool | np.bool_):
            raise BadOptionError(f"{name}: expected True or False, got {value!r}")
        return bool(value)
    if kind == "number":
        return _check_number(option, value)
    if kind == "choice":
        if value not in option.choice_names:
            raise BadOptionError(
                f"{name}: expected one of {', '.join(option.choice_names)}, got {value!r}"
            )
        return value
    if value is not None and not isinstance(value, str):  # a vertex group
        raise BadOptionError(f"{name}: expected a vertex group's name, got {value!r}")
    return value or None


class _TransferOptionsMethods:
    """The methods of :class:`TransferOptions`, whose fields are the table's options."""

    def __post_init__(self) -> None:
        for option in TRANSFER_OPTIONS:
            value = check_option(option, getattr(self, option.name))
            object.__setattr__(self, option.name, value)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The options' names, in order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_keywords(cls, keywords: Mapping[str, Any], base=None):
        """``base`` (the defaults if None) with ``keywords`` changed: a function's keyword
        arguments, where an unknown name is a ``TypeError`` as it is for any function."""
        unknown = sorted(set(keywords) - set(cls.names()))
        if unknown:
            raise TypeError(
                f"unexpected option {', '.join(map(repr, unknown))}; "
                f"the options are {', '.join(cls.names())}"
            )
        return dataclasses.replace(base or cls(), **keywords)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]):
        """Options from a plain mapping (a JSON object, a parsed command line); the names left
        out keep their defaults, an unknown name is a :class:`~errors.BadOptionError`."""
        if not isinstance(values, Mapping):
            raise BadOptionError(f"options: expected a mapping of names to values, got {values!r}")
        unknown = sorted(set(values) - set(cls.names()))
        if unknown:
            raise BadOptionError(
                f"unknown option {', '.join(map(repr, unknown))}; "
                f"the options are {', '.join(cls.names())}"
            )
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain types, for JSON (:meth:`from_dict` reads it back)."""
        return dataclasses.asdict(self)

    @property
    def preset(self) -> QualityPreset:
        return QUALITY_PRESETS[self.quality]


_FIELD_TYPES = {"flag": bool, "switch": bool, "number": float, "choice": str}
# One field per row of transfer_option_table.py, in its order, with its default.
TransferOptions = dataclasses.make_dataclass(
    "TransferOptions",
    [
        (o.name, _FIELD_TYPES.get(o.kind, str | None), dataclasses.field(default=o.default))
        for o in TRANSFER_OPTIONS
    ],
    bases=(_TransferOptionsMethods,),
    frozen=True,
    namespace={"__module__": __name__},
)
TransferOptions.__doc__ = """How to transfer: the options of every transfer, one field per row of
``transfer_option_table.py`` (documented in ``api.transfer_shape_key``).

Every value is checked when the options are made: a wrong one is a
:class:`~errors.BadOptionError` naming it. A vertex group given as ``""`` is no group.
"""


DEFAULT_OPTIONS = TransferOptions()
