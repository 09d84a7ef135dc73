# SPDX-License-Identifier: GPL-3.0-or-later
"""The options of a :class:`~solver.Transfer`, checked once and then read-only.

Per-solve choices (``ratio``, ``pinned``, ``method``, and a solve's own ``tolerance`` or
``repair_inversions``) are arguments of :meth:`~solver.Transfer.solve` instead: they never
change what a ``Transfer`` has precomputed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .input_checks import (
    check_choice,
    check_flag,
    check_number,
    check_time_limit,
    check_tolerance,
    check_whole_number,
)

# The stopping rule's default share of the target's size: the loosest that leaves every vertex
# of every case bench/stopping_rule.py measures within 1% of a mean edge of a solve run as far
# as round-off allows.
DEFAULT_TOLERANCE = 3e-6
# The gradient term's weight where the gradients are ambiguous, in edge-spring units: steadies
# the soft modes distance springs cannot hold (bench/energy_ablations.py).
DEFAULT_REGULARIZATION = 0.2
STIFFNESS_CHOICES = ("deformed", "target")
SOLVER_CHOICES = ("lbfgs", "newton")
FRAMES_CHOICES = ("local", "world")
EQUILIBRIUM_CHOICES = ("ambiguous", "everywhere")


@dataclass(frozen=True)
class TransferOptions:
    """Every option of a :class:`~solver.Transfer` (its keyword arguments, with their defaults).

    Checked when made: a wrong type or value raises ``ValueError`` naming the option, what
    was expected and what came. Numbers must be numbers (a string such as ``"0.1"`` is
    refused, not converted), switches must be ``True`` or ``False`` (Python or NumPy bools;
    ``0``, ``1`` and strings are refused, since ``"no"`` would read as true).

    Attributes
    ----------
    bending : bool
        Add bending springs across interior edges.
    internal : bool
        Add internal springs through the volume of closed parts.
    regularization : float, >= 0
        Weight of the deformation-gradient term where the springs decide, in units of the
        springs' own stretching stiffness (the edge springs' length per unit of area). 0 is
        the paper's pure mass-spring equilibrium there; a small weight holds the soft bending
        modes that distance springs cannot hold on flat or gently curved skin.
        ``docs/benchmarks.md`` has the measurements behind the default.
    equilibrium : {"ambiguous", "everywhere"}
        Where the equilibrium of the springs is solved. "ambiguous": where the transferred
        gradients are ambiguous (they change when taken in each triangle's own frame: an
        eyelid unfolding over the eye), with a margin, the rest staying at the
        deformation-gradient transfer, which is as close to every reference measured there
        (:mod:`solver.gradient_ambiguity`). "everywhere": over the whole mesh with
        ``regularization`` on every triangle, the seed's equilibrium (kept for comparisons).
    stiffness : {"deformed", "target"}
        Spring constants ``1 / r`` from the transferred rest length (the seed's choice) or from
        the target's rest length.
    tolerance : float in (0, 1)
        Stop when no vertex is predicted to move further than this fraction of the target's
        size (the diagonal of its bounding box): the largest move of the minimiser's full
        step, the distance still to go on its local model.
    max_iterations : whole number >= 1
        Cap on the minimiser's iterations (per stage).
    max_seconds : float > 0
        Cap on the minimiser's time (per stage); ``inf`` for none.
    keep_static : bool
        Vertices that the source does not move keep their target positions exactly.
    static_tolerance : float >= 0
        A vertex is static if it moves less than this many mean edge lengths.
    solver : {"lbfgs", "newton"}
        L-BFGS with the prefactored spring Laplacian as first Hessian guess, or
        Newton-Raphson with the projected Hessian factorised every iteration (slow beyond a
        few thousand vertices; kept as the seed's reference method).
    multigrid : {"auto", True, False}
        Replace the factorisations of the fine level (spring Laplacian, gradient Laplacian) by
        V-cycles over the mesh hierarchy. Less memory and a cheaper setup, but more and dearer
        iterations: slower than the factorised path on every mesh measured, so "auto" uses it
        only from ``solver.fixed_sets.MULTIGRID_MIN_FREE`` free vertices, where the factors'
        memory would outgrow 4 GiB (docs/benchmarks.md).
    repair_inversions : bool
        When the springs flip triangles that the deformation-gradient guess kept upright,
        re-solve with a locally stronger regulariser there (:mod:`solver.inversion_repair`).
    frames : {"local", "world"}
        Which axes the stretch solve takes what it borrows from the source besides the stretch
        ratios (its starting guess, the regulariser's gradients, the offset guide, where the
        parts nothing holds are placed, the normals the inversion repair checks): the
        target's own, turned part by part as far as the target stands turned from the source
        (:mod:`solver.local_frames`), or the source's world axes after one global similarity
        fit, which bends a target's limbs about the source's axes when the two stand in
        different rest poses (kept for comparisons).
    """

    bending: bool = True
    internal: bool = True
    regularization: float = DEFAULT_REGULARIZATION
    equilibrium: str = "ambiguous"
    stiffness: str = "deformed"
    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = 1000
    max_seconds: float = float("inf")
    keep_static: bool = True
    static_tolerance: float = 1e-4
    solver: str = "lbfgs"
    multigrid: str | bool = "auto"
    repair_inversions: bool = True
    frames: str = "local"

    def __post_init__(self) -> None:
        checked = {
            "bending": check_flag("bending", self.bending),
            "internal": check_flag("internal", self.internal),
            "regularization": check_number("regularization", self.regularization),
            "equilibrium": check_choice("equilibrium", self.equilibrium, EQUILIBRIUM_CHOICES),
            "stiffness": check_choice("stiffness", self.stiffness, STIFFNESS_CHOICES),
            "tolerance": check_tolerance(self.tolerance),
            "max_iterations": check_whole_number("max_iterations", self.max_iterations),
            "max_seconds": check_time_limit("max_seconds", self.max_seconds),
            "keep_static": check_flag("keep_static", self.keep_static),
            "static_tolerance": check_number("static_tolerance", self.static_tolerance),
            "solver": check_choice("solver", self.solver, SOLVER_CHOICES),
            "multigrid": _check_multigrid(self.multigrid),
            "repair_inversions": check_flag("repair_inversions", self.repair_inversions),
            "frames": check_choice("frames", self.frames, FRAMES_CHOICES),
        }
        # Frozen: the checked values (plain floats, ints and bools) replace what came.
        for name, value in checked.items():
            object.__setattr__(self, name, value)


def _check_multigrid(value) -> str | bool:
    """``"auto"``, or a switch (a Python or NumPy bool) that forces multigrid on or off."""
    if isinstance(value, str) and value == "auto":
        return value
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise ValueError(f"multigrid: expected 'auto', True or False, got {value!r}")
