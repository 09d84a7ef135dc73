# SPDX-License-Identifier: GPL-3.0-or-later
"""One stage of a stretch solve, run and reported: the solve itself, the repair, its patch.

Every stage minimises an energy over some free vertices with the minimiser the options choose
and adds a :class:`~solver.diagnostics.LevelReport` to the solve's
:class:`~solver.diagnostics.TransferInfo`. Whether its answer becomes the result's is decided
afterwards (an inversion repair that did not help is dropped), so reporting the stage and
keeping its answer are two steps: :func:`minimize_stage`, then :func:`keep_stage_answer`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .diagnostics import LevelReport, TransferInfo
from .equilibrium_solvers import Preconditioner, SolveStats, lbfgs, newton_raphson
from .spring_energy import SpringEnergy
from .transfer_options import TransferOptions


def minimize_stage(
    energy: SpringEnergy,
    start: np.ndarray,
    preconditioner: Preconditioner | None,
    reference: float,
    info: TransferInfo,
    stage: str,
    options: TransferOptions,
    move_tolerance: float,
    curvature: Sequence[tuple[np.ndarray, np.ndarray, float]] = (),
) -> tuple[np.ndarray, SolveStats]:
    """Run the minimiser ``options`` choose from ``start`` and report the stage in ``info``.

    Parameters
    ----------
    energy : SpringEnergy
        What is minimised, over its layout's free vertices.
    start : (f, 3) float array
        The free vertices' starting positions.
    preconditioner : callable or None
        L-BFGS's first Hessian guess (unused by Newton-Raphson).
    reference : float
        The net force at the target rest: the stage's residuals are reported relative to it.
    info : TransferInfo
        Gets the stage's iterations and its :class:`~solver.diagnostics.LevelReport`; its
        ``tolerance`` and ``max_iterations`` are this solve's.
    stage : str
        The stage's name in the report ("solve", "repair (patch)", ...).
    options : TransferOptions
        Which minimiser (``solver``) and its time cap (``max_seconds``).
    move_tolerance : float
        The stopping rule: the stage stops once no vertex is predicted to move further (a
        length, ``info.tolerance`` times the target's size).
    curvature : sequence of L-BFGS curvature pairs
        A nearby solve's last pairs, to start L-BFGS's memory with.

    Returns
    -------
    (f, 3) float array, SolveStats
        The answer and the minimiser's statistics (L-BFGS's final curvature pairs among
        them); :func:`keep_stage_answer` makes them the result's once the answer is kept.
    """
    # A force this small is round-off: nothing is left to move.
    tolerance = 1e-13 * reference
    caps = dict(
        max_iterations=info.max_iterations,
        max_seconds=options.max_seconds,
        move_tolerance=move_tolerance,
    )
    if options.solver == "newton":
        y, stats = newton_raphson(energy, start, tolerance, **caps)
    else:
        y, stats = lbfgs(energy, start, tolerance, preconditioner, curvature=curvature, **caps)
    info.iterations += stats.iterations
    info.stages.append(
        LevelReport(
            stage,
            len(energy.layout.free),
            energy.n_free,
            stats.method,
            stats.iterations,
            stats.gradient_norm / reference,
            stats.seconds,
            stats.converged,
            [(t, g / reference) for t, g in stats.trace],
        )
    )
    return y, stats


def keep_stage_answer(info: TransferInfo, stats: SolveStats, reference: float, stage: str) -> None:
    """The kept answer's energy, residual and convergence become the result's (``info``'s),
    with a warning when its stage stopped short of the tolerance."""
    info.energy = stats.energy
    info.relative_residual = stats.gradient_norm / reference
    info.predicted_move = stats.predicted_move
    info.converged = stats.converged
    if not stats.converged:
        info.warnings.append(
            f"the {stage} stopped with a vertex still to move {stats.predicted_move:.2e} "
            f"(tolerance {info.move_tolerance:.2e}) after {stats.iterations} iterations"
            + (" (line search stalled)" if stats.stalled else "")
        )
