# SPDX-License-Identifier: GPL-3.0-or-later
"""Every transfer option, defined once: its name, kind, default, the panel's label and tooltip,
the command line's help, its choices, and whether a transferred key records it.

What shows or reads an option is made from this table: ``TransferOptions`` and its checks
(``blender_data/options.py``), the panel's and the key records' properties, ``batch.py``'s
arguments, a job task's fields (``command_line/job_files.py``) and the API's documentation.
Adding an option is a row here and its use where the solver is called
(``blender_data/solver_bridge.py``).

Standard library only, and importing nothing of the extension: the lowest module of the house,
which a farm's submitter reads job files with, without Blender or NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class OptionChoice:
    """One value of a choice option: its name, the panel's label and its tooltip (a quality
    preset: its stopping rule instead, from which the tooltip is made)."""

    name: str
    label: str
    description: str
    tolerance: float | None = None  # a quality: stop when no vertex would move further
    max_iterations: int | None = None  # a quality: at most this many iterations per stage


def tolerance_text(tolerance: float) -> str:
    """A tolerance as it is written: ``1e-4``, ``3e-6``."""
    return f"{tolerance:.0e}".replace("e-0", "e-")


@dataclass(frozen=True)
class TransferOption:
    """One option of every transfer.

    ``kind`` says what it holds and how the command line gives it: ``"flag"`` (off by default,
    ``--name`` turns it on), ``"switch"`` (``--name`` / ``--no-name``), ``"number"``,
    ``"choice"`` (one of ``choices``) or ``"vertex group"`` (a target vertex group's name, or
    none). ``description`` is the panel's tooltip and the API's documentation; ``help`` the
    command line's, without its default, which is added from ``default``.
    """

    name: str
    kind: str
    default: bool | float | str | None
    label: str
    description: str
    help: str
    choices: tuple[OptionChoice, ...] = ()
    recorded: bool = False  # kept on each transferred key, to solve it again at another ratio
    metavar: str | None = None
    limit: float | None = None  # a number: its values lie in [-limit, limit]

    @property
    def choice_names(self) -> tuple[str, ...]:
        return tuple(choice.name for choice in self.choices)

    @property
    def option(self) -> str:
        """Its command-line option: ``--keep-static``."""
        return "--" + self.name.replace("_", "-")


KINDS = ("flag", "switch", "number", "choice", "vertex group")

TRANSFER_OPTIONS: tuple[TransferOption, ...] = (
    TransferOption(
        "replace",
        "flag",
        False,
        "Replace Existing",
        "Overwrite a target key of the same name (it keeps its place, drivers and value) "
        "instead of adding a new one with a .001 suffix",
        "overwrite the target's keys of the same names (otherwise new ones get .001)",
    ),
    TransferOption(
        "ratio",
        "number",
        1.0,
        "Ratio",
        "0 keeps the target, 1 transfers fully, above 1 exaggerates",
        "0 keeps the target, 1 transfers fully, above 1 exaggerates",
        metavar="R",
        limit=10.0,  # the solver's (MAX_RATIO): checked where the two meet
    ),
    TransferOption(
        "method",
        "choice",
        "stretch",
        "Method",
        "How the deformation is carried onto the target",
        "stretch ratios, deformation gradients (world axes), the plain offset copy, or "
        "deformation gradients in the target's own frames",
        choices=(
            OptionChoice("stretch", "Stretch", "Transfer spring stretch ratios (this method)"),
            OptionChoice(
                "deformation_gradient",
                "Deformation Gradient",
                "Transfer per-triangle deformation gradients",
            ),
            OptionChoice(
                "offset", "Offset", "Copy vertex offsets: T + ratio (S~ - S), for comparison"
            ),
            OptionChoice(
                "local_deformation_gradient",
                "Local Deformation Gradient",
                "Transfer per-triangle deformation gradients turned into the target's own frames",
            ),
        ),
        recorded=True,
    ),
    TransferOption(
        "quality",
        "choice",
        "balanced",
        "Quality",
        "The solver's stopping rule and iteration cap",
        "the solver's tolerance and iteration cap",
        # "balanced" is the solver's own default tolerance (DEFAULT_TOLERANCE, checked where
        # the two meet), within 1% of an edge of a far tighter solve on every case measured
        # (bench/stopping_rule.py); "fast" is for previews and quick looks, "precise" for a
        # result that must not move when solved again. Their tooltips are made from these.
        choices=(
            OptionChoice("fast", "Fast", "", tolerance=1e-4, max_iterations=300),
            OptionChoice("balanced", "Balanced", "", tolerance=3e-6, max_iterations=1000),
            OptionChoice("precise", "Precise", "", tolerance=1e-7, max_iterations=5000),
        ),
        recorded=True,
    ),
    TransferOption(
        "keep_static",
        "switch",
        True,
        "Keep Unchanged Regions Exact",
        "Vertices the source does not move keep their target positions exactly",
        "vertices the source does not move keep their target positions exactly",
        recorded=True,
    ),
    TransferOption(
        "pin_group",
        "vertex group",
        None,
        "Pin Group",
        "Target vertex group held at the target's rest shape; a weight w keeps that share of "
        "the vertex where the target has it",
        "a vertex group of each target held at its rest shape (a weight w keeps that share of "
        "the vertex where the target has it)",
        recorded=True,
        metavar="GROUP",
    ),
    TransferOption(
        "mask_group",
        "vertex group",
        None,
        "Mask Group",
        "Target vertex group the new key is limited to (the key's own vertex group)",
        "a vertex group of each target the keys (or the cache) are limited to",
        metavar="GROUP",
    ),
    TransferOption(
        "bending",
        "switch",
        True,
        "Bending Springs",
        "Springs across interior edges",
        "bending springs across interior edges",
        recorded=True,
    ),
    TransferOption(
        "internal",
        "switch",
        True,
        "Internal Springs",
        "Springs through the volume of closed parts",
        "internal springs through closed volumes",
        recorded=True,
    ),
    TransferOption(
        "accept_unconverged",
        "flag",
        False,
        "Keep Unconverged Results",
        "Write a key even when the solver stops before its tolerance (an error otherwise)",
        "write results the solver stopped on before its tolerance (an error otherwise)",
        recorded=True,
    ),
    TransferOption(
        "other_topology",
        "flag",
        False,
        "Other Topology (Experimental)",
        "Accept a target with its own vertices and faces: its vertices are bound to the "
        "source's surface from geometry. Poses carry well; in a face an expression can slide "
        "onto the part next to it (docs/solver.md)",
        "accept a target of its own topology, its vertices bound to the source's surface from "
        "geometry (experimental: in a face an expression can slide; docs/solver.md)",
        recorded=True,
    ),
)
OPTIONS_BY_NAME = {option.name: option for option in TRANSFER_OPTIONS}
assert all(option.kind in KINDS for option in TRANSFER_OPTIONS)
