# SPDX-License-Identifier: GPL-3.0-or-later
"""The inversion repair: where the springs flipped triangles, the gradient transfer takes over.

Distance springs cannot tell a triangle from its mirror image, so a solve can settle with
small triangles folded over (the paper's inversion weakness); the deformation-gradient term
can, and the gradient transfer the solve started from had those triangles upright. Around
every triangle the springs flipped but the gradient transfer did not (``BOOSTED_RINGS`` rings
of vertices), the gradient term's weight is first raised to the trusted weight of
:mod:`solver.gradient_ambiguity` and the solve resumed from its answer over a patch of
``PATCH_RINGS`` rings more, the rest of the region held where the solve left it. Where that
still leaves triangles flipped that the gradient transfer kept upright and whose gradients
are not ambiguous (there the gradient transfer is trusted, so it is right to keep it), the
vertices around them are held where the gradient transfer put them and the patch solved
again. Each attempt is kept only if fewer triangles are inverted in all.

Nothing is remembered between solves: the same shape and options give the same answer
whatever was solved before.
"""

from __future__ import annotations

import numpy as np

from .diagnostics import TransferInfo
from .equilibrium_problems import Problems
from .gradient_ambiguity import TRUSTED_WEIGHT, EquilibriumRegion
from .mesh_topology import any_corner
from .prepared_shapes import PreparedShape
from .solve_stages import keep_stage_answer, minimize_stage
from .target_setup import TargetSetup

# Rings of vertices around each flipped triangle where the gradient term takes the trusted
# weight (or, in the second attempt, the vertices are held at the gradient transfer).
BOOSTED_RINGS = 2
# The repair solves this many rings around its boosted vertices, the rest of the region held
# where the solve left it: the flips are local, and so is what mends them.
PATCH_RINGS = 4


def repair_inversions(
    setup: TargetSetup,
    problems: Problems,
    region: EquilibriumRegion,
    shape: PreparedShape,
    guess: np.ndarray,
    positions: np.ndarray,
    guess_inverted: np.ndarray,
    info: TransferInfo,
    whole: bool,
    move_tolerance: float,
) -> np.ndarray:
    """The repaired answer, or ``positions`` itself when there is nothing to repair or the
    repair did not help (``info`` says which, and gets the stages it ran).

    ``region`` is the one the solve ran over (``whole`` over every spring), ``guess`` the
    gradient transfer it started from and whose positions the vertices outside it keep,
    ``guess_inverted`` its inverted triangles.
    """
    upright_in_guess = ~guess_inverted
    rows = region_rows(setup, region)
    inverted_now = inverted_in(setup, positions, shape, guess_inverted, rows)
    flipped = inverted_now & upright_in_guess
    if not flipped.any() or region.n_free == 0:
        return positions
    before = int(np.count_nonzero(inverted_now))
    best, best_count, kept = positions, before, None
    op = setup.gradient
    # Per triangle, whether its gradient is trusted: its weight is mostly the trusted one.
    trusted = np.ones(len(setup.triangles), dtype=bool)
    trusted[op.triangle_index] = region.weights >= 0.5 * TRUSTED_WEIGHT
    for attempt in ("repair", "repair (held)"):
        if attempt == "repair (held)":
            flipped &= trusted
            if not flipped.any():
                break
        near = np.zeros(setup.n_vertices, dtype=bool)
        near[setup.triangles[flipped].ravel()] = True
        near = setup.mesh.grow(near, BOOSTED_RINGS)
        patch = setup.mesh.grow(near, PATCH_RINGS) & region.free
        held_at_guess = np.zeros(setup.n_vertices, dtype=bool)
        if attempt == "repair":
            boosted = any_corner(near, setup.triangles[op.triangle_index])
            weights = np.where(boosted, np.maximum(region.weights, TRUSTED_WEIGHT), region.weights)
            attempt_region = EquilibriumRegion(patch, weights, region.seeds)
        else:
            held_at_guess = near
            attempt_region = EquilibriumRegion(patch & ~near, region.weights, region.seeds)
        if attempt_region.n_free == 0:
            break
        fixed = np.where(held_at_guess[:, None], guess, best)
        answer, stats, reference = _resolve(
            setup,
            problems,
            attempt_region,
            shape,
            guess,
            fixed,
            info,
            attempt,
            whole,
            move_tolerance,
        )
        inverted = inverted_in(setup, answer, shape, guess_inverted, rows)
        count = int(np.count_nonzero(inverted))
        if count < best_count:
            best, best_count, kept = answer, count, (stats, reference, attempt)
            flipped = inverted & upright_in_guess
        if not flipped.any():
            break
    if kept is None:
        info.warnings.append("the inversion repair did not help and was discarded")
        return positions
    keep_stage_answer(info, *kept)
    info.repaired_inversions = before - best_count
    return best


def region_rows(setup: TargetSetup, region: EquilibriumRegion) -> np.ndarray:
    """The triangles with a corner among ``region``'s free vertices: the only ones a solve
    over it can turn."""
    return np.flatnonzero(any_corner(region.free, setup.triangles))


def inverted_in(
    setup: TargetSetup,
    positions: np.ndarray,
    shape: PreparedShape,
    guess_inverted: np.ndarray,
    rows: np.ndarray,
) -> np.ndarray:
    """The inverted triangles of ``positions``, which differ from the gradient transfer's
    (``guess_inverted``) only on ``rows``."""
    inverted = np.array(guess_inverted, copy=True)
    inverted[rows] = setup.inverted(positions, shape, rows)
    return inverted


def _resolve(
    setup: TargetSetup,
    problems: Problems,
    region: EquilibriumRegion,
    shape: PreparedShape,
    guess: np.ndarray,
    start: np.ndarray,
    info: TransferInfo,
    stage: str,
    whole: bool,
    move_tolerance: float,
):
    """``region``'s equilibrium from ``start``, its other vertices held where ``start`` has
    them; parts it frees whole are placed onto the gradient transfer ``guess``."""
    problem = problems.problem(setup, region, shape, start, whole)
    free_index = problem.free_index
    energy, reference = problem.energy, problem.reference
    answer = np.array(start, copy=True)
    answer[free_index], stats = minimize_stage(
        energy,
        start[free_index],
        problem.preconditioner,
        reference,
        info,
        stage,
        setup.options,
        move_tolerance,
    )
    return setup.place_floating(answer, guess, region.free), stats, reference
