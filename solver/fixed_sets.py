# SPDX-License-Identifier: GPL-3.0-or-later
"""What a :class:`~solver.Transfer` precomputes per set of held vertices: its fixed sets.

Which vertices a solve holds (static, pinned, loose) decides the unknowns of the
deformation-gradient transfer, so it decides its factorised Laplacian, and which parts nothing
holds. A :class:`FixedSet` holds those; :class:`FixedSets` builds one on first use and keeps
the most used, since every shape with the same held vertices (a slider drag, the frames of an
animation) reuses it. The springs' own matrices depend on where a shape's gradients are
ambiguous, so they are built per solve over that region (:func:`spring_preconditioner`), and
kept by the :class:`~solver.Transfer` when a region comes back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .deformation_gradient import DeformationGradientSolver
from .lru_cache import LRUCache
from .multigrid import MultigridPreconditioner, restricted_prolongations
from .sparse_factorization import FactorizedSPD
from .spring_energy import FreeLayout
from .target_setup import TargetSetup

if TYPE_CHECKING:
    from collections.abc import ValuesView

# "auto" switches multigrid on from this many free vertices. Below it the factorised path was
# faster on every mesh measured, though heavier; about twice the largest one would take its
# factors past 4 GiB, where multigrid's lighter memory has to decide (an extrapolation;
# docs/benchmarks.md, "Multigrid").
MULTIGRID_MIN_FREE = 500_000


@dataclass
class FixedSet:
    """What depends on which vertices are held: built once, reused by every shape."""

    free: np.ndarray
    gradient_solver: DeformationGradientSolver
    floating_parts: np.ndarray  # parts with no held vertex, placed by rigid alignment
    grids: list | None = None  # prolongations, when multigrid replaces the factors
    key: bytes = b""


class FixedSets:
    """The fixed sets of one ``Transfer``, by held vertices.

    Built on first use from the pair's :class:`~solver.target_setup.TargetSetup` (gradient
    operator, hierarchy, parts, options); at most ``size`` are kept, and the least used goes
    first: a run of shapes that each hold other vertices (a batch of keys) must not push out
    the set the slider keeps using.
    """

    def __init__(self, size: int) -> None:
        self._cache: LRUCache[bytes, FixedSet] = LRUCache(size, keep_most_used=True)

    def get(self, setup: TargetSetup, held: np.ndarray) -> FixedSet:
        """The fixed set holding ``held`` (bool per vertex), built if new."""
        key = np.packbits(held).tobytes()
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        return self._cache.put(key, build_fixed_set(setup, held, key))

    def clear(self) -> None:
        self._cache.clear()

    def values(self) -> ValuesView[FixedSet]:
        return self._cache.values()

    def __len__(self) -> int:
        return len(self._cache)


def build_fixed_set(setup: TargetSetup, held: np.ndarray, key: bytes = b"") -> FixedSet:
    """Gradient solver and floating parts for ``held`` vertices."""
    free = ~held
    grids = None
    if use_multigrid(setup, int(free.sum())):
        grids = restricted_prolongations(setup.hierarchy, free)
    gradient_solver = DeformationGradientSolver(
        setup.gradient, held, multigrid=grids, laplacian=setup.laplacian_dg
    )
    held_parts = np.zeros(setup.n_parts, dtype=bool)
    held_parts[setup.part[held & setup.mesh.vertex_used]] = True
    return FixedSet(free, gradient_solver, ~held_parts, grids, key)


def spring_preconditioner(
    layout: FreeLayout,
    preconditioner_weights: np.ndarray,
    regularization_unit: float,
    grids: list | None,
) -> Callable[[np.ndarray], np.ndarray]:
    """Prefactored (or, with ``grids``, multigrid) spring Laplacian with the gradient term.

    ``preconditioner_weights`` are per spring of the layout's network (0 leaves a spring out);
    the Laplacian is over ``layout``'s free vertices, the gradient term's weighted Laplacian
    (the layout's quadratic) added at ``regularization_unit``.
    """
    # Parts with nothing held float freely: a shift far below any stiffness keeps the
    # Laplacian definite without changing it elsewhere.
    lap = layout.laplacian(
        preconditioner_weights[layout.spring_index], regularization_unit, diagonal_shift=1e-6
    )
    if grids is not None:
        return MultigridPreconditioner(lap, grids)
    return FactorizedSPD(lap).solve


def use_multigrid(setup: TargetSetup, n_free: int) -> bool:
    """Whether ``setup``'s options take V-cycles instead of factors for ``n_free`` unknowns."""
    choice = setup.options.multigrid
    if not setup.hierarchy or choice is False:
        return False
    return choice is True or n_free >= MULTIGRID_MIN_FREE
