# SPDX-License-Identifier: GPL-3.0-or-later
"""The exceptions Stretch Transfer raises, by category: operators catch these and only these.

Whenever one is raised, nothing has been written to Blender. ``batch.py`` turns each category
into its exit code; a caller that only wants to know that a transfer failed catches the base,
:class:`StretchTransferError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..solver import TransferInfo


class StretchTransferError(Exception):
    """Bad input or a transfer that cannot be done; the message says what is wrong.

    Whenever this is raised, nothing has been written to Blender.
    """


class MissingInputError(StretchTransferError):
    """Something named is not there: an object, a shape key, a vertex group, a key's record or
    its source."""


class MismatchError(StretchTransferError):
    """Objects that cannot be paired: not a mesh, no faces, other vertex counts or connectivity
    than the source (without ``other_topology``, or a target the source does not cover with
    it), modifiers that add or remove vertices, a transform that cannot be undone."""


class UnsafeTargetError(StretchTransferError):
    """A target that must not be written: linked from a library or a library override (its new
    keys would not be saved), sharing the source's mesh, in Edit Mode, or changed since the
    solve."""


class BadOptionError(StretchTransferError):
    """An option or argument that is not what it must be: an unknown method or quality, a ratio
    or frame out of range, an empty key name, values the solver refuses."""


class NotConvergedError(StretchTransferError):
    """The solver stopped before reaching its tolerance (or failed numerically), so the result
    was not written.

    Attributes
    ----------
    info : TransferInfo or None
        The solver's report (``relative_residual``, ``iterations``, ``warnings``); None when the
        solve failed before it could report.
    target_name, key_name : str
        Which key on which object could not be solved.
    """

    def __init__(
        self, message: str, info: TransferInfo | None, target_name: str, key_name: str
    ) -> None:
        super().__init__(message)
        self.info = info
        self.target_name = target_name
        self.key_name = key_name


class CannotWriteError(StretchTransferError):
    """A file cannot be written: a point cache, a .blend file, a report."""


@dataclass(frozen=True)
class Problem:
    """Why something cannot be done, in a sentence, and the error it raises as.

    Checks return one (or None) rather than raise, so that an operator's ``poll`` can show the
    sentence under a greyed-out button; :func:`require` raises it.
    """

    message: str
    error: type[StretchTransferError]

    def __str__(self) -> str:
        return self.message[:1].upper() + self.message[1:]


def require(problem: Problem | None) -> None:
    """Raise the error a problem names, with its sentence; nothing if there is none."""
    if problem is not None:
        raise problem.error(str(problem))
