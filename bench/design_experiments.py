# SPDX-License-Identifier: GPL-3.0-or-later
"""The measurements behind the solver's design choices, reproducible one by one.

    python bench/design_experiments.py guess           # starting guess: T, offset copy, DG
    python bench/design_experiments.py regularization  # weight of the gradient term
    python bench/design_experiments.py stiffness       # k = 1/r of T~ or of T
    python bench/design_experiments.py struts          # internal springs on / off
    python bench/design_experiments.py preconditioner  # which springs the factor holds
    python bench/design_experiments.py cascade         # coarse-level start vs DG start
    python bench/design_experiments.py repair          # inversion repair on / off

Each prints a markdown table (docs/benchmarks.md quotes them). Iteration counts and errors do
not depend on machine load; seconds do (quote medians of quiet runs).

They study the seed's equilibrium over the whole mesh (``equilibrium="everywhere"``), not the
solver's default over the ambiguous regions, with the gradient term's weight ``c`` in the
seed's unit (every spring's length per area, of which the seed's default was 0.03): the solver
now counts it in edge springs' length per area, so :func:`seed_transfer` converts. Where they
solved tighter than the seed's default (1e-5 against 3e-5 of the net force), they now solve
as much tighter than the stopping rule's default (:data:`TIGHT_TOLERANCE`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import time
from types import SimpleNamespace

import numpy as np
from cases import ict, makehuman, procedural

import solver.equilibrium_problems as equilibrium_problems
from solver import Transfer
from solver.mesh_hierarchy import build_hierarchy
from solver.rigid_alignment import fit_rigid
from solver.springs import BEND, EDGE, INTERNAL, SHEAR
from solver.target_setup import TargetSetup
from solver.transfer_options import TransferOptions

# The seed's default weight of the gradient term, in the seed's unit (see seed_transfer).
SEED_REGULARIZATION = 0.03
# A third of the stopping rule's default (a share of the target's size a vertex may still
# move), as 1e-5 was a third of the seed's default relative force.
TIGHT_TOLERANCE = 1e-6
# Per case and spring options: how many of the solver's regularisation units make the seed's.
_SEED_UNITS: dict[tuple, float] = {}


def seed_unit(setup: TargetSetup) -> float:
    """The seed's regularisation unit (every spring's length per area) in the solver's (the
    edge springs' length per area): the whole network's length over the edges'."""
    edge_length = setup.regularization_unit * float(setup.gradient.area.sum())
    return float(setup.whole_network.rest_target.sum()) / edge_length


def seed_transfer(case, c: float = SEED_REGULARIZATION, **options) -> Transfer:
    """A ``Transfer`` of ``case`` solving the springs over the whole mesh with the gradient
    term at ``c`` in the seed's unit; ``options`` are the other keyword arguments.

    The unit is measured once per case and spring options, on a setup at ``c = 0`` (it
    depends on which springs there are: struts off shortens the network), so that every ``c``
    weighs what it weighed in the seed's experiments.
    """

    def build(regularization: float) -> Transfer:
        return Transfer(
            case.source_rest,
            case.target_rest,
            case.faces,
            equilibrium="everywhere",
            regularization=regularization,
            **options,
        )

    key = (
        case.name,
        options.get("bending", TransferOptions.bending),
        options.get("internal", TransferOptions.internal),
    )
    if key not in _SEED_UNITS:
        probe = build(0.0)
        _SEED_UNITS[key] = seed_unit(probe.setup)
        if c == 0:
            return probe
    return build(c * _SEED_UNITS[key])


def errors(t: Transfer, x: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """Mean and max vertex error in mean edge lengths, after a rigid fit when nothing holds
    the result in place (then placement is arbitrary)."""
    if not np.any(np.all(x == t.target_rest, axis=1)):
        x = fit_rigid(x, reference).apply(x)
    e = np.linalg.norm(x - reference, axis=1) / t.edge_scale
    return float(e.mean()), float(e.max())


def eq1_fidelity(t: Transfer, x: np.ndarray, deformed: np.ndarray) -> float:
    """RMS relative gap between realised edge lengths and eq. 1's rest lengths (moving edges)."""
    network = t.setup.whole_network
    pairs = network.pairs
    length = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    d = np.linalg.norm(deformed[pairs[:, 0]] - deformed[pairs[:, 1]], axis=1)
    rest = t.setup.rest_lengths(network, d, 1.0)
    moving = (network.springs.kinds == EDGE) & (np.abs(rest / network.rest_target - 1) > 1e-6)
    return float(np.sqrt(np.mean(((length - rest) / rest)[moving] ** 2)))


def solve_from(t: Transfer, case, start: np.ndarray):
    """Solve ``case`` starting from ``start`` and nothing else.

    The solver starts from the lowest-energy of its candidates (the gradient transfer, a warm
    start), so its minimisation is given ``start`` as the only one; the held vertices stay at
    the gradient transfer and parts that nothing holds are placed onto it, as in its own solve.
    """
    minimize = t._minimize

    def forced(problem, shape, guess, initial, carried, info):
        free = problem.region.free
        given = np.where(free[:, None], start, guess)
        positions = minimize(problem, shape, given, None, None, info)
        info.start = "forced"
        return t.setup.place_floating(positions, guess, free)

    t._minimize = forced
    try:
        return t.solve(case.source_deformed)
    finally:
        del t._minimize


@contextlib.contextmanager
def built_preconditioners():
    """The spring preconditioners built meanwhile, in order (a solve builds its own first,
    then the inversion repair's)."""
    built = []
    build = equilibrium_problems.spring_preconditioner

    def record(*args):
        built.append(build(*args))
        return built[-1]

    equilibrium_problems.spring_preconditioner = record
    try:
        yield built
    finally:
        equilibrium_problems.spring_preconditioner = build


def row(*cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def real_cases():
    mh = makehuman(targets=(1,))
    picked = [c for c in mh if " walk " in c.name or " wave " in c.name or "mouth-open" in c.name]
    return procedural((10_000,)) + picked + ict(subjects=(0,), expressions=(0, 5))


def guess_experiment() -> None:
    print(row("case", "start", "iterations", "solve s", "relative residual at start"))
    print(row(*["---"] * 5))
    for case in real_cases():
        t = seed_transfer(case, max_iterations=5000)
        dg = t.solve(case.source_deformed, method="deformation_gradient").positions
        offset = t.solve(case.source_deformed, method="offset").positions
        for name, start in (
            ("target rest", t.target_rest),
            ("offset copy", offset),
            ("deformation gradient", dg),
        ):
            r = solve_from(t, case, start)
            trace = r.info.stages[0].residual_trace
            print(
                row(
                    case.name,
                    name,
                    r.info.stages[0].iterations,
                    f"{r.info.stages[0].seconds:.2f}",
                    f"{trace[0][1]:.3f}",
                )
            )


def regularization_experiment() -> None:
    print(
        row(
            "case",
            "c (seed's unit)",
            "iterations",
            "solve s",
            "eq. 1 edge-length RMS gap",
            "error mean / max",
            "inverted",
        )
    )
    print(row(*["---"] * 7))
    for case in real_cases():
        for c in (0.0, 0.01, 0.03, 0.1, 0.3):
            t = seed_transfer(
                case,
                c,
                tolerance=TIGHT_TOLERANCE,
                max_iterations=20000,
                repair_inversions=False,
            )
            r = t.solve(case.source_deformed)
            mean, worst = errors(t, r.positions, case.reference)
            print(
                row(
                    case.name,
                    c,
                    r.info.iterations,
                    f"{r.info.seconds['solve']:.2f}",
                    f"{eq1_fidelity(t, r.positions, case.source_deformed):.4f}",
                    f"{mean:.3f} / {worst:.2f}",
                    r.info.inverted_triangles,
                )
            )
        dg = t.solve(case.source_deformed, method="deformation_gradient").positions
        mean, worst = errors(t, dg, case.reference)
        print(
            row(
                case.name,
                "DG alone",
                "",
                "",
                f"{eq1_fidelity(t, dg, case.source_deformed):.4f}",
                f"{mean:.3f} / {worst:.2f}",
                "",
            )
        )


def stiffness_experiment() -> None:
    print(
        row(
            "case",
            "iterations (1/r of T~)",
            "iterations (1/r of T)",
            "max difference (edges)",
            "mean difference (edges)",
        )
    )
    print(row(*["---"] * 5))
    for case in real_cases():
        runs = {}
        for k in ("deformed", "target"):
            t = seed_transfer(case, stiffness=k)
            runs[k] = t.solve(case.source_deformed)
        gap = np.linalg.norm(runs["deformed"].positions - runs["target"].positions, axis=1)
        print(
            row(
                case.name,
                runs["deformed"].info.iterations,
                runs["target"].info.iterations,
                f"{gap.max() / t.edge_scale:.3f}",
                f"{gap.mean() / t.edge_scale:.4f}",
            )
        )


def struts_experiment() -> None:
    print(row("case", "c (seed's unit)", "struts", "error mean / max", "inverted", "iterations"))
    print(row(*["---"] * 6))
    cases = procedural((2_000, 10_000)) + [
        c for c in makehuman(targets=(1,)) if " wave " in c.name or "mouth-open" in c.name
    ]
    for case in cases:
        for c in (0.0, 0.03):
            for internal in (True, False):
                t = seed_transfer(
                    case,
                    c,
                    internal=internal,
                    tolerance=TIGHT_TOLERANCE,
                    max_iterations=20000,
                )
                r = t.solve(case.source_deformed)
                mean, worst = errors(t, r.positions, case.reference)
                print(
                    row(
                        case.name,
                        c,
                        "on" if internal else "off",
                        f"{mean:.3f} / {worst:.2f}",
                        r.info.inverted_triangles,
                        r.info.iterations,
                    )
                )


def preconditioner_experiment() -> None:
    print(row("case", "springs in the factor", "factor non-zeros (M)", "iterations", "solve s"))
    print(row(*["---"] * 5))
    choices = {
        "edge + shear": lambda k, r, h: np.isin(k, (EDGE, SHEAR)),
        "+ struts <= 8 edges (default)": lambda k, r, h: (
            np.isin(k, (EDGE, SHEAR)) | ((k == INTERNAL) & (r <= 8 * h))
        ),
        "+ bending": lambda k, r, h: (
            np.isin(k, (EDGE, SHEAR, BEND)) | ((k == INTERNAL) & (r <= 8 * h))
        ),
        "all springs": lambda k, r, h: np.ones(len(k), bool),
    }
    for case in real_cases():
        t = seed_transfer(case)
        whole = t.setup.whole_network
        floor = 1e-3 * t.edge_scale
        for name, pick in choices.items():
            inside = pick(whole.springs.kinds, whole.rest_target, t.edge_scale)
            # The whole network is the setup's, kept once built: swapped for one whose factor
            # holds the picked springs (at the energy's own constants: only which ones counts).
            t.setup._whole = dataclasses.replace(
                whole,
                preconditioner_weights=np.where(
                    inside, 1.0 / np.maximum(whole.rest_target, floor), 0.0
                ),
            )
            t.forget_shapes()  # the preconditioners kept were built from the previous choice
            with built_preconditioners() as built:
                t.solve(case.source_deformed)
            r = t.solve(case.source_deformed)  # the factor kept: the solve alone is timed
            factor = built[0] if built else None
            fill = getattr(getattr(factor, "__self__", None), "fill", "")
            print(row(case.name, name, fill, r.info.iterations, f"{r.info.seconds['solve']:.2f}"))


def cascade_experiment() -> None:
    print(row("case", "start", "coarse vertices", "coarse s", "fine iterations", "fine s"))
    print(row(*["---"] * 6))
    for case in procedural((50_000,)) + makehuman(targets=(1,), expressions=False):
        t = seed_transfer(case)
        t.solve(case.source_deformed)
        base = t.solve(case.source_deformed)
        print(
            row(
                case.name,
                "deformation gradient",
                "",
                "",
                base.info.iterations,
                f"{base.info.seconds['solve']:.2f}",
            )
        )
        dg = t.solve(case.source_deformed, method="deformation_gradient").positions
        levels = build_hierarchy(case.target_rest, t.triangles, coarsest=500)
        p = None
        for level in levels:
            p = level.prolongation if p is None else p @ level.prolongation
            coarse = seed_transfer(
                SimpleNamespace(
                    name=f"{case.name}, {len(level.vertices)} vertices",
                    source_rest=case.source_rest[level.vertices],
                    target_rest=case.target_rest[level.vertices],
                    faces=level.triangles,
                )
            )
            start = time.perf_counter()
            rc = coarse.solve(case.source_deformed[level.vertices])
            coarse_seconds = time.perf_counter() - start
            guess = dg + p @ (rc.positions - dg[level.vertices])
            r = solve_from(t, case, guess)
            print(
                row(
                    case.name,
                    "coarse solve, correction prolongated",
                    len(level.vertices),
                    f"{coarse_seconds:.2f}",
                    r.info.stages[0].iterations,
                    f"{r.info.stages[0].seconds:.2f}",
                )
            )


def repair_experiment() -> None:
    print(row("case", "repair", "inverted (in guess)", "error mean / max", "extra s"))
    print(row(*["---"] * 5))
    cases = ict(subjects=(0, 2), expressions=(0, 5, 7, 8)) + makehuman(targets=(1,), poses=False)
    for case in cases:
        t = seed_transfer(case)
        for repair in (False, True):
            r = t.solve(case.source_deformed, repair_inversions=repair)
            mean, worst = errors(t, r.positions, case.reference)
            print(
                row(
                    case.name,
                    "on" if repair else "off",
                    f"{r.info.inverted_triangles} ({r.info.inverted_in_guess})",
                    f"{mean:.3f} / {worst:.2f}",
                    f"{r.info.seconds.get('repair', 0.0):.2f}",
                )
            )


EXPERIMENTS = {
    "guess": guess_experiment,
    "regularization": regularization_experiment,
    "stiffness": stiffness_experiment,
    "struts": struts_experiment,
    "preconditioner": preconditioner_experiment,
    "cascade": cascade_experiment,
    "repair": repair_experiment,
}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    args = parser.parse_args()
    for name, run in EXPERIMENTS.items():
        if args.experiment in (name, "all"):
            print(f"\n### {name}\n")
            run()


if __name__ == "__main__":
    main()
