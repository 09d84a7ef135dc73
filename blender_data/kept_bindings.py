# SPDX-License-Identifier: GPL-3.0-or-later
"""A target of its own topology keeps its binding to the source in the .blend.

Binding a target of another topology to the source's surface (``Transfer(...,
target_faces=...)``) takes seconds; once found it is stored on the target object, as one ID
property, with the keys it served. The next transfer onto that target, in this session or
after the file is reopened, reads it back instead of finding it again while its digest
(:func:`~solver_bridge.binding_digest`) still matches; if anything it names has changed, the
binding is found again and stored over the old one.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..solver.surface_correspondence import (
    Correspondence,
    SurfaceBinding,
    check_correspondence,
)

# The target's ID property holding its binding.
BINDING_PROPERTY = "stretch_transfer_binding"


def read_binding(target: bpy.types.Object, digest: str, n_source: int) -> Correspondence | None:
    """The binding kept on ``target`` when its digest is ``digest``, else None (none kept, an
    older one, or one that is not a binding onto a source of ``n_source`` vertices: it is then
    found again)."""
    kept = target.get(BINDING_PROPERTY)
    if kept is None or not hasattr(kept, "get") or kept.get("digest") != digest:
        return None
    try:
        n = len(target.data.vertices)
        corners = np.array(kept["corners"], dtype=np.int64).reshape(n, 3)
        weights = np.array(kept["weights"], dtype=np.float64).reshape(n, 3)
        distance = np.array(kept["distance"], dtype=np.float64).reshape(n)
        folded = float(kept["folded_share"])
        landmarks = int(kept["landmarks"])
        correspondence = Correspondence(
            SurfaceBinding(corners, weights), distance, folded, landmarks
        )
        check_correspondence(correspondence, n_source, n)
    except (KeyError, TypeError, ValueError):
        return None
    return correspondence


def keep_binding(target: bpy.types.Object, digest: str, correspondence: Correspondence) -> None:
    """Store ``correspondence`` on ``target`` under ``digest`` (over any kept before)."""
    binding = correspondence.binding
    target[BINDING_PROPERTY] = {
        "digest": digest,
        "corners": binding.corners.astype(np.int32).ravel().tolist(),
        "weights": binding.weights.astype(np.float64).ravel().tolist(),
        "distance": correspondence.distance.astype(np.float64).tolist(),
        "folded_share": float(correspondence.folded_share),
        "landmarks": int(correspondence.landmarks),
    }
