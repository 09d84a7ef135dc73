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
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..solver import DEFAULT_TOLERANCE, MAX_RATIO, METHODS
from .errors import BadOptionError

RATIO_LIMIT = MAX_RATIO  # the solver's ratios: [-RATIO_LIMIT, RATIO_LIMIT]


class QualityPreset(NamedTuple):
    """A Quality choice: the solver's stopping rule (it stops when no vertex would move further
    than ``tolerance`` times the mesh's size) and a cap on each stage's iterations."""

    label: str
    tolerance: float
    max_iterations: int

    @property
    def tolerance_text(self) -> str:
        """The tolerance as it is written: ``1e-4``, ``3e-6``."""
        return f"{self.tolerance:.0e}".replace("e-0", "e-")


# "balanced" is the solver's own default, within 1% of an edge of a far tighter solve on every
# case measured (bench/stopping_rule.py); "fast" is for previews and quick looks, "precise" for
# a result that must not move when solved again.
QUALITY_PRESETS: dict[str, QualityPreset] = {
    "fast": QualityPreset("Fast", 1e-4, 300),
    "balanced": QualityPreset("Balanced", DEFAULT_TOLERANCE, 1000),
    "precise": QualityPreset("Precise", 1e-7, 5000),
}
QUALITIES = tuple(QUALITY_PRESETS)
TRANSFER_METHODS = METHODS

METHOD_ITEMS = (
    ("stretch", "Stretch", "Transfer spring stretch ratios (this method)"),
    ("deformation_gradient", "Deformation Gradient", "Transfer per-triangle deformation gradients"),
    ("offset", "Offset", "Copy vertex offsets: T + ratio (S~ - S), for comparison"),
    (
        "local_deformation_gradient",
        "Local Deformation Gradient",
        "Transfer per-triangle deformation gradients turned into the target's own frames",
    ),
)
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
    if isinstance(ratio, bool | str) or not isinstance(ratio, int | float | np.number):
        raise BadOptionError(f"ratio: expected a number, got {ratio!r}")
    value = float(ratio)
    if not (np.isfinite(value) and abs(value) <= RATIO_LIMIT):
        raise BadOptionError(
            f"ratio: expected a number in [-{RATIO_LIMIT:g}, {RATIO_LIMIT:g}], got {value!r}"
        )
    return value


@dataclass(frozen=True)
class TransferOptions:
    """How to transfer: the options of every transfer (documented in ``api.transfer_shape_key``).

    Every value is checked when the options are made: a wrong one is a
    :class:`~errors.BadOptionError` naming it. A vertex group given as ``""`` is no group.
    """

    replace: bool = False
    ratio: float = 1.0
    method: str = "stretch"
    quality: str = "balanced"
    keep_static: bool = True
    pin_group: str | None = None
    mask_group: str | None = None
    bending: bool = True
    internal: bool = True
    accept_unconverged: bool = False

    def __post_init__(self) -> None:
        for name in ("replace", "keep_static", "bending", "internal", "accept_unconverged"):
            value = getattr(self, name)
            if not isinstance(value, bool | np.bool_):
                raise BadOptionError(f"{name}: expected True or False, got {value!r}")
            object.__setattr__(self, name, bool(value))
        object.__setattr__(self, "ratio", check_ratio(self.ratio))
        if self.method not in TRANSFER_METHODS:
            raise BadOptionError(
                f"method: expected one of {', '.join(TRANSFER_METHODS)}, got {self.method!r}"
            )
        if self.quality not in QUALITY_PRESETS:
            raise BadOptionError(
                f"quality: expected one of {', '.join(QUALITIES)}, got {self.quality!r}"
            )
        for name in ("pin_group", "mask_group"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, str):
                raise BadOptionError(f"{name}: expected a vertex group's name, got {value!r}")
            object.__setattr__(self, name, value or None)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The options' names, in order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_keywords(
        cls, keywords: Mapping[str, Any], base: TransferOptions | None = None
    ) -> TransferOptions:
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
    def from_dict(cls, values: Mapping[str, Any]) -> TransferOptions:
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


DEFAULT_OPTIONS = TransferOptions()
