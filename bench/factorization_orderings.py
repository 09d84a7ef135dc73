# SPDX-License-Identifier: GPL-3.0-or-later
"""Fill-reducing orderings for the solver's SuperLU factorisations, measured.

    python bench/factorization_orderings.py [--sizes 10000 50000 200000] [--hessian]

For each mesh (MakeHuman body and ICT face when the shared data is there, bent tubes of the
given sizes) and each matrix the solver factorises (the spring Laplacian that preconditions
L-BFGS, the deformation-gradient Laplacian, and with ``--hessian`` the 3n x 3n spring Hessian
of Newton-Raphson on meshes under 15k vertices), prints the factors' non-zeros, the time to
order and factorise (median of 3) and to solve for three right sides (median of 20), for
SuperLU's minimum degree on A + A^T, its COLAMD and our geometric nested dissection.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from cases import ict, makehuman, procedural

from solver import Transfer
from solver.gradient_ambiguity import whole_region
from solver.sparse_factorization import FactorizedSPD
from solver.spring_energy import FreeLayout, SpringEnergy


def median_ms(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


class _Colamd:
    """SuperLU's COLAMD (its default ordering), for comparison."""

    def __init__(self, matrix):
        self._lu = spla.splu(sp.csc_matrix(matrix), permc_spec="COLAMD", diag_pivot_thresh=0.0)
        self.fill = self._lu.L.nnz + self._lu.U.nnz

    def solve(self, rhs):
        return self._lu.solve(rhs)


ORDERINGS = {
    "minimum degree": lambda m, pts, block: FactorizedSPD(m, block=block),
    "nested dissection": lambda m, pts, block: FactorizedSPD(
        m, pts, block=block, ordering="nested_dissection"
    ),
    "COLAMD": lambda m, pts, block: _Colamd(m),
}


def matrices(case, hessian: bool):
    """The matrices the seed's whole-mesh equilibrium factorises (``equilibrium="everywhere"``:
    every vertex free, every spring), built as the solver builds them."""
    t = Transfer(
        case.source_rest, case.target_rest, case.faces, multigrid=False, equilibrium="everywhere"
    )
    setup = t.setup
    network = setup.whole_network
    free = np.ones(t.n_vertices, dtype=bool)
    # The gradient term over every triangle at the options' weight, in the regulariser's unit
    # (solver.equilibrium_problems). The factor's pattern, which decides fill and time, is
    # the same for any weights; so the springs are taken at the preconditioner's own weights
    # (1/r of the target) rather than at one shape's constants.
    region = whole_region(setup.gradient, ~free, t.options.regularization)
    _, quadratic = setup.quadratic(region)
    unit = setup.regularization_unit
    layout = FreeLayout(network.pairs, free, t.target_rest, quadratic=quadratic)
    lap = layout.laplacian(network.preconditioner_weights[layout.spring_index], unit)
    shift = 1e-6 * float(lap.diagonal().mean())
    yield "spring Laplacian", lap + sp.identity(lap.shape[0]) * shift, t.target_rest, 1
    dg = setup.laplacian_dg
    yield (
        "gradient Laplacian",
        dg + sp.identity(dg.shape[0]) * 1e-6 * dg.diagonal().mean(),
        (t.target_rest),
        1,
    )
    if hessian and t.n_vertices < 15_000:
        rest = setup.rest_lengths(
            network,
            np.linalg.norm(
                case.source_deformed[network.pairs[:, 0]]
                - case.source_deformed[network.pairs[:, 1]],
                axis=1,
            ),
            1.0,
        )
        energy = SpringEnergy(layout, rest, 1.0 / np.maximum(rest, 1e-3 * t.edge_scale), unit)
        h = energy.hessian(t.target_rest)
        yield (
            "spring Hessian (3n)",
            h + sp.identity(h.shape[0]) * 1e-9 * h.diagonal().mean(),
            (t.target_rest),
            3,
        )


def measure(build, matrix, points, block: int, rhs: np.ndarray) -> tuple[int, float, float]:
    """Factor non-zeros, order + factor ms (median of 3) and 3-column solve ms (median of 20)."""
    factors = []
    factor_ms = median_ms(lambda: factors.append(build(matrix, points, block)), 3)
    factor = factors[-1]
    solve_ms = median_ms(lambda: factor.solve(rhs), 20)
    return factor.fill, factor_ms, solve_ms


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="*", default=[10_000, 50_000])
    parser.add_argument("--hessian", action="store_true")
    args = parser.parse_args()
    cases = makehuman(targets=(1,), expressions=False)[:1] + ict(subjects=(0,), expressions=(0,))
    cases += procedural(tuple(args.sizes))
    print(
        "| mesh | vertices | matrix | ordering | factor non-zeros | order + factor ms | solve ms |"
    )
    print("|---|---|---|---|---|---|---|")
    for case in cases:
        label = case.name.split(" 0->")[0].split(" ->")[0]
        for name, matrix, points, block in matrices(case, args.hessian):
            rhs = np.random.default_rng(0).standard_normal((matrix.shape[0], 3))
            for ordering, build in ORDERINGS.items():
                if block == 3 and ordering == "COLAMD":
                    continue
                fill, factor_ms, solve_ms = measure(build, matrix, points, block, rhs)
                print(
                    f"| {label} | {len(case.source_rest)} | {name} | {ordering} | "
                    f"{fill:,} | {factor_ms:.0f} | {solve_ms:.1f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
