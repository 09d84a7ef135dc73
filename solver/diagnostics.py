# SPDX-License-Identifier: GPL-3.0-or-later
"""What a transfer reports about itself, and the inverted-triangle test."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .mesh_geometry import triangle_normals


@dataclass
class LevelReport:
    """One stage of the solve ("solve", "repair"): size, minimiser, how it went.

    ``residual_trace`` holds (seconds into the stage, relative residual) after each iteration.
    """

    stage: str
    vertices: int
    free_vertices: int
    method: str
    iterations: int
    relative_residual: float
    seconds: float
    converged: bool
    residual_trace: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class TransferInfo:
    """Diagnostics of one solve; :meth:`as_dict` gives plain types (for JSON reports).

    ``relative_residual`` is the net force at the result divided by the one at the target
    reference (where the new rest lengths first act); ``predicted_move`` is how far the
    minimiser's last full step would still have moved a vertex, the stopping rule's measure,
    against ``move_tolerance`` (``tolerance`` times the target's size). ``equilibrium_vertices``
    are the vertices the springs solved (where the gradients are ambiguous, with a margin),
    ``ambiguous_triangles`` the triangles that seeded that region. ``inverted_triangles`` counts
    triangles of the result whose normal points against the source deformed mesh's (carried
    onto the target by the source's local deformation, so a turned or reshaped target is
    judged fairly); ``source_inverted_triangles`` are those the source deformation itself
    flips, which are not counted against the result. ``start`` names the starting state the
    stretch solve took (the lowest-energy candidate). ``frames`` says which axes the source's
    gradients and offsets were taken in ("local": the target's own, see
    :mod:`solver.local_frames`); ``turned_triangles`` and ``largest_turn_degrees`` say how
    much of the target was found turned from the source's rest, and by how much at most.
    ``mirrored`` says that the target is a mirror image of the source (inside out under their
    shared faces), so the result is the mirror image of the transfer onto its reflection.
    ``correspondence`` is set for a target of its own topology: how far its vertices lie from
    the source fitted onto it (``median_distance``, ``largest_distance``, shares of its size)
    and the share of its triangles folded there (``folded_share``: flat or turned over).
    """

    method: str
    ratio: float
    converged: bool = True
    relative_residual: float = 0.0
    tolerance: float = 0.0  # the predicted move this solve stopped at, a share of the size
    move_tolerance: float = 0.0  # the same, as a length
    predicted_move: float = 0.0
    size: float = 0.0  # the target's size: the diagonal of its bounding box
    max_iterations: int = 0  # the cap on each stage's iterations this solve had
    energy: float = 0.0
    iterations: int = 0
    warm_started: bool = False
    start: str = ""
    frames: str = "world"
    turned_triangles: int = 0
    largest_turn_degrees: float = 0.0
    stages: list[LevelReport] = field(default_factory=list)
    multigrid_levels: list[int] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    inverted_triangles: int = 0
    inverted_in_guess: int = 0
    repaired_inversions: int = 0
    source_inverted_triangles: int = 0
    free_vertices: int = 0
    equilibrium_vertices: int = 0
    ambiguous_triangles: int = 0
    static_vertices: int = 0
    pinned_vertices: int = 0
    soft_pinned_vertices: int = 0
    loose_vertices: int = 0
    parts: int = 1
    mirrored: bool = False
    correspondence: dict[str, float] = field(default_factory=dict)
    springs: dict[str, int] = field(default_factory=dict)
    zero_length_springs: int = 0
    degenerate_polygons: int = 0
    degenerate_triangles: int = 0
    warnings: list[str] = field(default_factory=list)

    @property
    def remaining_move(self) -> float:
        """How far the last step would still have moved a vertex, as a share of the target's
        size: the stopping rule's measure, in the user's terms (0 when nothing was solved)."""
        return self.predicted_move / self.size if self.size > 0 else 0.0

    def as_dict(self) -> dict:
        return {**asdict(self), "remaining_move": self.remaining_move}


def inverted_triangles(
    result: np.ndarray,
    triangles: np.ndarray,
    expected_normals: np.ndarray,
    countable: np.ndarray,
) -> np.ndarray:
    """Mask of ``triangles`` whose normal in ``result`` opposes the ``expected_normals`` (one
    per triangle given), among those ``countable``.

    The expected normal is the target's rest normal mapped by the cofactor of the source's
    deformation gradient on that triangle (taken in the target's frame): for the source itself
    this is exactly the source deformed mesh's normal direction.
    """
    dot = np.einsum("ij,ij->i", triangle_normals(result, triangles), expected_normals)
    return countable & (dot <= 0)
