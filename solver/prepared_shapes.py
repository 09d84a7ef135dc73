# SPDX-License-Identifier: GPL-3.0-or-later
"""What a solve knows of one deformed source: its measurements, and the shape prepared from them.

A :class:`SourceShape` holds what depends on the deformed source alone (its deformation
gradients, the triangles it turns inside out, the vertices it leaves where they were); a
:class:`~solver.Transfer` keeps the last few, so that a ratio-slider drag measures its shape
once. A :class:`PreparedShape` is that shape made ready for one solve: at one ratio, in one
choice of frames. :class:`~solver.target_setup.TargetSetup` makes both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .deformation_gradient import GradientPowers
from .local_frames import RotationField


@dataclass
class SourceShape:
    """What depends on one deformed source but not on the ratio (cached for the slider)."""

    gradients: np.ndarray  # (t, 3, 3) deformation gradients in the aligned source's axes
    flipped: np.ndarray  # triangles the source itself turns inside out
    static: np.ndarray  # vertices the source does not move
    powers: GradientPowers | None = None
    turned: np.ndarray | None = None  # the gradients in the target's own frames
    turned_powers: GradientPowers | None = None

    def jacobians(self, ratio: float, frames: RotationField | None) -> np.ndarray:
        """The gradients to the power ``ratio``, in the target's ``frames`` when given."""
        if frames is None:
            if ratio == 1.0:
                return self.gradients
            if self.powers is None:
                self.powers = GradientPowers(self.gradients)
            return self.powers(ratio)
        if self.turned is None:
            self.turned = frames.turn_gradients(self.gradients)
        if ratio == 1.0:
            return self.turned
        if self.turned_powers is None:
            self.turned_powers = GradientPowers(self.turned)
        return self.turned_powers(ratio)


@dataclass
class PreparedShape:
    """One deformed source, prepared for solving."""

    ratio: float
    jacobians: np.ndarray  # (t, 3, 3) source gradients ** ratio, in the target's frames
    # (t, 3): where each target triangle's normal should point (its rest normal through the
    # cofactor of its gradient), and which triangles the inverted-triangle test counts
    expected_normals: np.ndarray
    countable: np.ndarray
    source_flipped: np.ndarray
    guide: np.ndarray  # target + ratio * (turned) source offsets
    static: np.ndarray
    deformed: np.ndarray
    # Names the deformed source and the choice of frames: what is remembered per shape
    # (inversion repairs) is keyed by it.
    digest: bytes
