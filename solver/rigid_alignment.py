# SPDX-License-Identifier: GPL-3.0-or-later
"""Best rigid (optionally similarity) fits between corresponding point sets (Kabsch/Umeyama)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .matrices_3x3 import apply_3x3, weighted_sum


@dataclass(frozen=True)
class RigidMotion:
    """``x -> scale * rotation @ x + translation``."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * apply_3x3(points, self.rotation) + self.translation


def fit_rigid(
    source: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    with_scale: bool = False,
) -> RigidMotion:
    """Motion that maps ``source`` points onto ``target`` best in weighted least squares.

    Parameters
    ----------
    source, target : (n, 3) float arrays
    weights : (n,) float array, optional
    with_scale : bool
        Also fit a uniform scale (Umeyama 1991).
    """
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if total <= 0 or len(source) == 0:
        return RigidMotion(np.eye(3), np.zeros(3))
    w = w / total
    mu_s = weighted_sum(w, source)
    mu_t = weighted_sum(w, target)
    a = source - mu_s
    b = target - mu_t
    cov = np.einsum("n,ni,nj->ij", w, b, a)
    u, sigma, vt = np.linalg.svd(cov)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ np.diag(d) @ vt
    scale = 1.0
    if with_scale:
        var = float(np.einsum("n,ni,ni->", w, a, a))
        scale = float(sigma @ d) / var if var > 0 else 1.0
    return RigidMotion(rotation, mu_t - scale * rotation @ mu_s, scale)


# A map whose smallest singular value is below this share of its largest flattens a direction
# (a flat sheet): mirroring such a mesh is the same as turning it, so it is not a mirror image.
FLAT_MAP = 0.05


def is_mirror_image(source: np.ndarray, target: np.ndarray) -> bool:
    """Whether ``target`` is a mirror image of ``source`` (corresponding points): the best
    linear map from the one onto the other turns space inside out.

    Under shared faces such a target is inside out: its triangles face the other way round
    its volume. Flat meshes are never mirror images (a mirrored sheet is a turned one).
    """
    if len(source) < 4:
        return False
    a = source - source.mean(axis=0)
    b = target - target.mean(axis=0)
    linear = np.einsum("ni,nj->ij", b, a) @ np.linalg.pinv(np.einsum("ni,nj->ij", a, a))
    sigma = np.linalg.svd(linear, compute_uv=False)
    if not sigma[0] > 0 or sigma[2] < FLAT_MAP * sigma[0]:
        return False
    return bool(np.linalg.det(linear) < 0)


def align_parts(
    points: np.ndarray,
    guide: np.ndarray,
    part: np.ndarray,
    movable: np.ndarray,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """Move every part flagged ``movable`` rigidly onto ``guide`` (best fit); others stay.

    Parameters
    ----------
    points, guide : (n, 3) float arrays
    part : (n,) int array
        Part label of each vertex.
    movable : (parts,) bool array
    weights : (n,) float array, optional
    """
    out = np.array(points, dtype=np.float64, copy=True)
    for p in np.flatnonzero(movable):
        idx = np.flatnonzero(part == p)
        w = None if weights is None else weights[idx]
        motion = fit_rigid(points[idx], guide[idx], w)
        out[idx] = motion.apply(points[idx])
    return out
