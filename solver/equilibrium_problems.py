# SPDX-License-Identifier: GPL-3.0-or-later
"""The equilibrium a stretch solve minimises over one region, put together.

A region (:class:`~solver.gradient_ambiguity.EquilibriumRegion`: its free vertices and the
gradient term's weight on each triangle) becomes a problem for one shape: the springs it feels
with their lengths on both rests, eq. 1's rest lengths and the spring constants, the springs'
layout over the free vertices with every other vertex held where the gradient transfer put
it, the gradient operator's rows it covers, the energy, and the factorised preconditioner.
The preconditioner holds each spring's own constant (of the shape's transferred length, as
the energy does), which needs half the iterations the target's rest lengths need where the
springs stretch far (docs/benchmarks.md, "Where the springs act"). The :class:`Problems` of a
``Transfer`` keep the last few factorisations: a problem that comes back (the same shape
solved at another quality) does not factorise again.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .fixed_sets import spring_preconditioner, use_multigrid
from .gradient_ambiguity import EquilibriumRegion
from .lru_cache import LRUCache
from .multigrid import restricted_prolongations
from .prepared_shapes import PreparedShape
from .spring_energy import FreeLayout, SpringEnergy
from .target_setup import NetworkLengths, TargetSetup


@dataclass
class RegionProblem:
    """One shape's equilibrium over one region: its springs, energy and preconditioner."""

    region: EquilibriumRegion
    network: NetworkLengths
    energy: SpringEnergy
    preconditioner: Callable[[np.ndarray], np.ndarray] | None
    key: bytes
    reference: float  # the net force at the target rest, the unit residuals are reported in

    @property
    def free_index(self) -> np.ndarray:
        return self.energy.layout.free_index


def problem_key(region: EquilibriumRegion, shape: PreparedShape, whole: bool) -> bytes:
    """Names a problem: the region's free vertices and weights, and the shape at its ratio."""
    digest = hashlib.blake2b(digest_size=16)
    digest.update(np.packbits(region.free).tobytes())
    digest.update(np.ascontiguousarray(region.weights).tobytes())
    digest.update(shape.digest + np.float64(shape.ratio).tobytes())
    digest.update(b"whole" if whole else b"around")
    return digest.digest()


class Problems:
    """Builds the problems of one ``Transfer`` and keeps the last ``size`` preconditioners."""

    def __init__(self, size: int) -> None:
        self._preconditioners: LRUCache[bytes, tuple] = LRUCache(size)
        # The last region's springs and their layout without the gradient term: the repair
        # re-weights the same region.
        self._last: tuple | None = None
        # The last region's springs gathered for a shape, with their rest lengths and
        # constants: a repair's patch inside it takes its own from them.
        self._gathered: tuple | None = None

    def clear(self) -> None:
        self._preconditioners.clear()
        self._last = None
        self._gathered = None

    def _springs(
        self,
        setup: TargetSetup,
        free: np.ndarray,
        shape: PreparedShape,
        shape_key: bytes,
        whole: bool,
    ) -> tuple[NetworkLengths, np.ndarray, np.ndarray]:
        """The springs a solve over ``free`` feels (all with ``whole``), their rest lengths
        for ``shape`` and their constants: within the last region gathered for the same
        shape, taken from its springs (the same springs in the same order, so the same
        answer)."""
        gathered = self._gathered
        if (
            not whole
            and gathered is not None
            and gathered[0] == shape_key
            and not np.any(free & ~gathered[1])
        ):
            network, rest, stiffness = gathered[2:]
            keep = setup.network_within(network, free)
            return network.subset(keep), rest[keep], stiffness[keep]
        network = setup.network(None if whole else free)
        rest, stiffness = setup.spring_constants(network, shape)
        if not whole:
            self._gathered = (shape_key, np.array(free, copy=True), network, rest, stiffness)
        return network, rest, stiffness

    def problem(
        self,
        setup: TargetSetup,
        region: EquilibriumRegion,
        shape: PreparedShape,
        fixed_positions: np.ndarray,
        whole: bool,
    ) -> RegionProblem:
        """``shape``'s problem over ``region`` with its other vertices at ``fixed_positions``:
        over the whole network when ``whole`` (the seed's equilibrium everywhere), else over
        the springs the region feels."""
        shape_key = shape.digest + np.float64(shape.ratio).tobytes()
        free_key = np.packbits(region.free).tobytes() + shape_key
        free_key += b"whole" if whole else b"around"
        last = self._last
        if last is not None and last[0] == free_key and np.array_equal(last[1], fixed_positions):
            network, springs_layout, rest, stiffness = last[2:]
        else:
            network, rest, stiffness = self._springs(setup, region.free, shape, shape_key, whole)
            springs_layout = FreeLayout(network.pairs, region.free, fixed_positions)
            self._last = (
                free_key,
                np.array(fixed_positions, copy=True),
                network,
                springs_layout,
                rest,
                stiffness,
            )
        layout, rows = setup.layout(network, region, fixed_positions, springs_layout)
        free_index = layout.free_index
        energy = setup.energy(
            layout, rest, stiffness, rows, region, shape, fixed_positions[free_index]
        )
        _, g_ref = energy.energy_gradient(setup.target_rest[free_index])
        key = problem_key(region, shape, whole)
        cached = self._preconditioners.get(key)
        if cached is None:
            preconditioner = None
            if layout.n_free and setup.options.solver == "lbfgs":
                grids = None
                if use_multigrid(setup, layout.n_free):
                    grids = restricted_prolongations(setup.hierarchy, region.free)
                # The springs the preconditioner holds, at the energy's own constants.
                weights = np.where(network.preconditioner_weights > 0, stiffness, 0.0)
                preconditioner = spring_preconditioner(
                    layout, weights, setup.regularization_unit, grids
                )
            cached = self._preconditioners.put(key, (preconditioner,))
        return RegionProblem(region, network, energy, cached[0], key, energy.gradient_norm(g_ref))
