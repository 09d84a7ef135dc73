# SPDX-License-Identifier: GPL-3.0-or-later
"""Would a compiled smoother, or algebraic multigrid, let multigrid beat the factorised solve?

    pip install pyamg   # not a project dependency: this measures whether it should become one
    python bench/experiment_pyamg_multigrid.py {mg,gs,sa} 200000

(``mg`` needs no pyamg.)

``mg``: the solver's own V-cycle (Chebyshev-Jacobi smoothing); ``gs``: the same hierarchy
with pyamg's compiled symmetric Gauss-Seidel as the smoother (forward before the coarse
correction, backward after, so the cycle stays symmetric); ``sa``: pyamg's smoothed
aggregation as L-BFGS's preconditioner (the gradient transfer keeps its factor). Each solves
the springs over the whole mesh (``equilibrium="everywhere"``, the seed's equilibrium these
results measured), not only where the gradients are ambiguous. An experiment: it swaps solver
internals at run time on purpose. Results: docs/benchmarks.md, "Measured and not adopted".
"""

from __future__ import annotations

import sys
import time

import numpy as np
import scipy.sparse as sp
from cases import procedural

import solver.equilibrium_problems as equilibrium_problems
import solver.multigrid as multigrid
from solver import Transfer


def _pyamg():
    """pyamg, imported only by the modes that use it (``mg`` runs without)."""
    try:
        import pyamg
        import pyamg.relaxation.relaxation
    except ModuleNotFoundError as error:
        raise SystemExit(
            "the gs and sa modes need pyamg, which is not a project dependency: "
            "pip install pyamg (or run the mg mode)"
        ) from error
    return pyamg


def gauss_seidel_cycle(self, index: int, b: np.ndarray) -> np.ndarray:
    if index == len(self.levels):
        return self.coarse.solve(b)
    level = self.levels[index]
    x = _sweep(level.matrix, b, np.zeros_like(b), "forward")
    residual = b - level.matrix @ x
    x = x + level.prolongation @ self._cycle(index + 1, level.restriction @ residual)
    return _sweep(level.matrix, b, x, "backward")


def _sweep(a, b: np.ndarray, x: np.ndarray, direction: str) -> np.ndarray:
    a = sp.csr_matrix(a)
    out = np.empty_like(x)
    gauss_seidel = _pyamg().relaxation.relaxation.gauss_seidel
    for k in range(b.shape[1]):
        column = np.ascontiguousarray(x[:, k])
        gauss_seidel(a, column, np.ascontiguousarray(b[:, k]), iterations=1, sweep=direction)
        out[:, k] = column
    return out


def aggregation_preconditioner(layout, preconditioner_weights, regularization_unit, grids):
    """:func:`solver.fixed_sets.spring_preconditioner`'s matrix, smoothed aggregation's cycle."""
    lap = layout.laplacian(preconditioner_weights[layout.spring_index], regularization_unit)
    lap = sp.csr_matrix(lap + sp.identity(lap.shape[0]) * 1e-6 * float(lap.diagonal().mean()))
    cycle = _pyamg().smoothed_aggregation_solver(lap, max_coarse=3000).aspreconditioner(cycle="V")

    def apply(v: np.ndarray) -> np.ndarray:
        return np.stack([cycle @ np.ascontiguousarray(v[:, k]) for k in range(v.shape[1])], 1)

    return apply


def main() -> None:
    mode, size = sys.argv[1], int(sys.argv[2])
    if mode in ("gs", "sa"):
        _pyamg()  # fail here, before the case is built, when it is missing
    if mode == "gs":
        multigrid.MultigridPreconditioner._cycle = gauss_seidel_cycle
    elif mode == "sa":
        # The one module that builds the spring preconditioners (the solve's and the inversion
        # repair's) holds its own name for it.
        equilibrium_problems.spring_preconditioner = aggregation_preconditioner
    case = procedural((size,))[0]
    for _ in range(2):
        start = time.perf_counter()
        t = Transfer(
            case.source_rest,
            case.target_rest,
            case.faces,
            multigrid=mode != "sa",
            equilibrium="everywhere",
        )
        first_result = t.solve(case.source_deformed)
        first = time.perf_counter() - start
        t.forget_shapes()
        again = t.solve(case.source_deformed)
        stage = again.info.stages[0]
        print(
            f"{mode} {size}: first {first:.2f} s, further {again.info.seconds['total']:.2f} s, "
            f"{stage.iterations} iterations at {1e3 * stage.seconds / stage.iterations:.0f} ms, "
            f"factorise {first_result.info.seconds['factorize']:.2f} s",
            flush=True,
        )


if __name__ == "__main__":
    main()
