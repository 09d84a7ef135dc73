# SPDX-License-Identifier: GPL-3.0-or-later
"""Constants of the solver changed for one benchmark run, the same way in every script.

The solver reads some constants as default arguments, fixed when its functions were defined:
these set them where the solver reads them.
"""

from __future__ import annotations

from argparse import ArgumentParser, Namespace


def add_frame_options(parser: ArgumentParser) -> None:
    """``--dead-zone LOW HIGH`` and ``--joint-reach R``: the target frames' constants."""
    parser.add_argument(
        "--dead-zone",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        help="solver.local_frames.DEAD_ZONE_DEGREES for this run",
    )
    parser.add_argument(
        "--joint-reach", type=float, help="solver.chained_frames.JOINT_REACH for this run"
    )


def apply_frame_options(args: Namespace) -> None:
    """Set what :func:`add_frame_options` read, in the solver already imported."""
    from solver import chained_frames, local_frames

    if args.joint_reach is not None:
        chained_frames.JOINT_REACH = args.joint_reach
    if args.dead_zone is not None:
        local_frames.rest_rotation_field.__kwdefaults__["dead_zone_degrees"] = tuple(args.dead_zone)
