# SPDX-License-Identifier: GPL-3.0-or-later
"""Landmarks given as vertex indices, written as the vertex groups a transfer reads them from.

A landmark of a target of its own topology is a pair of vertex groups of one name, starting
with :data:`~.pairs.LANDMARK_PREFIX`, on the source and on the target (:func:`.pairs.
read_landmarks`). A script or a pipeline that knows the pairs as indices writes them here, and
the transfer, the panel and a ``.blend`` saved for a farm then see the same landmarks.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import bpy
import numpy as np

from .errors import BadOptionError
from .pairs import LANDMARK_PREFIX, require_mesh


def _vertex_ids(ob: bpy.types.Object, vertices: Sequence[int], name: str) -> list[int]:
    """``vertices`` as sorted unique indices of ``ob``, or a :class:`BadOptionError` naming
    what is wrong."""
    try:
        ids = np.asarray(vertices)
    except (TypeError, ValueError) as error:
        raise BadOptionError(f"Landmark '{name}': vertices of '{ob.name}': {error}") from None
    if ids.ndim != 1 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
        raise BadOptionError(
            f"Landmark '{name}': expected one or more vertex indices of '{ob.name}', "
            f"got {vertices!r}"
        )
    n = len(ob.data.vertices)
    outside = ids[(ids < 0) | (ids >= n)]
    if len(outside):
        raise BadOptionError(
            f"Landmark '{name}': '{ob.name}' has vertices 0 to {n - 1}, not {int(outside[0])}"
        )
    return [int(i) for i in np.unique(ids)]


def set_landmark(
    source: bpy.types.Object,
    target: bpy.types.Object,
    name: str,
    source_vertices: Sequence[int],
    target_vertices: Sequence[int],
) -> str:
    """Make ``source_vertices`` of ``source`` and ``target_vertices`` of ``target`` one landmark:
    a vertex group of that name on each (weight 1), replacing the vertices of a group of that
    name. Returns the group's name: ``name``, with :data:`LANDMARK_PREFIX` before it unless it
    starts so. Every index is checked before anything is written."""
    return set_landmarks(source, target, {name: (source_vertices, target_vertices)})[0]


def set_landmarks(
    source: bpy.types.Object,
    target: bpy.types.Object,
    landmarks: Mapping[str, tuple[Sequence[int], Sequence[int]]],
) -> list[str]:
    """:func:`set_landmark` for each of ``landmarks`` (name: (source vertices, target
    vertices)), every one checked before any is written. Returns the groups' names."""
    require_mesh(source, "source")
    require_mesh(target, "target")
    if landmarks and source == target:
        raise BadOptionError(
            f"Landmarks onto '{target.name}': the source and the target are one object"
        )
    checked = []
    named: dict[str, str] = {}
    for name, (source_vertices, target_vertices) in landmarks.items():
        if not isinstance(name, str) or not name.strip():
            raise BadOptionError(f"Landmark: expected a name, got {name!r}")
        group_name = name if name.startswith(LANDMARK_PREFIX) else LANDMARK_PREFIX + name
        if len(group_name) > 63:  # Blender cuts longer names, and the two could then differ
            raise BadOptionError(f"Landmark '{group_name}': a name of at most 63 characters")
        if group_name in named:  # "Chin" and "LandmarkChin" are one group
            raise BadOptionError(
                f"Landmarks '{named[group_name]}' and '{name}': both are the vertex group "
                f"'{group_name}'; give one of them another name"
            )
        named[group_name] = name
        ids = {
            ob: _vertex_ids(ob, v, group_name)
            for ob, v in ((source, source_vertices), (target, target_vertices))
        }
        checked.append((group_name, ids))
    for group_name, ids in checked:
        for ob, members in ids.items():
            group = ob.vertex_groups.get(group_name) or ob.vertex_groups.new(name=group_name)
            group.remove(list(range(len(ob.data.vertices))))
            group.add(members, 1.0, "REPLACE")
    return [group_name for group_name, _ in checked]
