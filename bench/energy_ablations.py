# SPDX-License-Identifier: GPL-3.0-or-later
"""Why the seed's equilibrium fell behind its own start, and where the springs earn their cost.

    python bench/energy_ablations.py   # about 15 minutes; writes bench/results/energy_ablations.md
    python bench/energy_ablations.py --quick  # body 0 as the source only

Cases: MakeHuman's four expression units between all six ordered pairs of the three bodies
(artists' sculpts as references), the cross-pose expressions (a lowered, turned head) and the
two poses. Every figure is ``rel`` (expressions as they lie, poses after a rigid fit) divided by
the ``rel`` of the solve's own start, the deformation-gradient transfer in the target's frames
with the still vertices held (``method="local_deformation_gradient"``): below 1 the springs
help, above 1 they pull the shape away from the reference.

Three tables:

1. The seed's equilibrium over the whole mesh (``equilibrium="everywhere"``, the solve before
   this change) and its parts taken out one at a time: bending springs, struts, the seed's
   stiffness ``k = 1/r`` (against ``1/r_T``), the gradient term's weight (0 is the paper's pure
   springs), the held still vertices.
2. Where that equilibrium gains or loses against its start, by how ambiguous the transferred
   gradients are around each vertex (:func:`solver.gradient_ambiguity.gradient_ambiguity`):
   summed squared error of the start minus that of the equilibrium, over the vertices whose
   largest ambiguity falls in each band.
3. The shipped model (springs only around ambiguous gradients) and its variants.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
from cases import crosspose, makehuman_pairs

from solver import Transfer
from solver.rigid_alignment import fit_rigid

RESULTS = Path(__file__).resolve().parent / "results" / "energy_ablations.md"
UNITS = ("mouth-open", "mouth-corner-puller", "eyebrows-left-extern-up", "eye-left-closure")
EVERYWHERE = dict(equilibrium="everywhere")
SEED_VARIANTS = {
    "seed's equilibrium everywhere (before)": {},
    "without bending springs": dict(bending=False),
    "without struts": dict(internal=False),
    "k = 1/r_T": dict(stiffness="target"),
    "gradient weight x3": dict(regularization=0.6),
    "gradient weight x10": dict(regularization=2.0),
    "gradient weight x40": dict(regularization=8.0),
    "pure springs (weight 0)": dict(regularization=0.0),
    "still vertices free": dict(keep_static=False),
}
SHIPPED_VARIANTS = {
    "shipped: around ambiguous gradients": {},
    "  without bending springs": dict(bending=False),
    "  without struts": dict(internal=False),
    "  k = 1/r_T": dict(stiffness="target"),
    "  pure springs where ambiguous (weight 0)": dict(regularization=0.0),
    "  without the inversion repair": dict(repair_inversions=False),
}
BANDS = ((0.0, 0.3), (0.3, 1.0), (1.0, 1.5), (1.5, np.inf))


def group_of(name: str) -> str:
    if name.startswith("crosspose"):
        return "cross-pose expressions"
    for unit in UNITS:
        if unit in name:
            return unit
    return "poses"


def placed(positions: np.ndarray, case) -> np.ndarray:
    """``positions`` as ``rel`` compares them: fitted rigidly onto the reference for a pose."""
    if case.expression:
        return positions
    return fit_rigid(positions, case.reference).apply(positions)


def vertex_ambiguity(t: Transfer, case) -> np.ndarray:
    """Per vertex, the largest ambiguity of the gradients of its triangles."""
    shape = t._prepare_shape(np.asarray(case.source_deformed, float), 1.0, t.frames)
    ambiguity = t.setup.ambiguity(shape.jacobians)
    out = np.zeros(t.n_vertices)
    np.maximum.at(out, t.triangles.ravel(), np.repeat(ambiguity, 3))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="body 0 as the source only")
    args = parser.parse_args()
    cases = makehuman_pairs() + crosspose("expr")
    if args.quick:
        cases = [c for c in cases if " 0->" in c.name or c.name.startswith("crosspose")]
    ratios: dict[str, dict[str, list[float]]] = {}
    bands = {g: np.zeros((len(BANDS), 2)) for g in (*UNITS, "cross-pose expressions", "poses")}
    shipped_its: list[int] = []
    for case in cases:
        group = group_of(case.name)
        base = Transfer(case.source_rest, case.target_rest, case.faces)
        start = base.solve(case.source_deformed, method="local_deformation_gradient").positions
        rel_start = case.relative_error(start)
        rows = {}
        for label, options in SEED_VARIANTS.items():
            t = Transfer(case.source_rest, case.target_rest, case.faces, **EVERYWHERE, **options)
            result = t.solve(case.source_deformed).positions
            rows[label] = case.relative_error(result) / rel_start
            if not options:  # where the seed's equilibrium gains and loses
                gain = np.sum((placed(start, case) - case.reference) ** 2, axis=1) - np.sum(
                    (placed(result, case) - case.reference) ** 2, axis=1
                )
                ambiguity = vertex_ambiguity(base, case)
                for k, (low, high) in enumerate(BANDS):
                    inside = (ambiguity >= low) & (ambiguity < high)
                    bands[group][k] += (gain[inside].sum(), np.count_nonzero(inside))
        for label, options in SHIPPED_VARIANTS.items():
            t = (
                base
                if not options
                else Transfer(case.source_rest, case.target_rest, case.faces, **options)
            )
            r = t.solve(case.source_deformed)
            rows[label] = case.relative_error(r.positions) / rel_start
            if not options:
                shipped_its.append(r.info.iterations)
        for label, value in rows.items():
            ratios.setdefault(label, {}).setdefault(group, []).append(value)
        print(case.name, " ".join(f"{v:.2f}" for v in rows.values()), flush=True)
    groups = list(bands)
    header = "| variant | " + " | ".join(groups) + " |"
    rule = "|---|" + "---|" * len(groups)

    def table(labels) -> list[str]:
        lines = [header, rule]
        for label in labels:
            cells = []
            for g in groups:
                values = ratios[label].get(g)
                cells.append("" if not values else f"{np.mean(values):.2f} ({max(values):.2f})")
            lines.append(f"| {label.strip()} | " + " | ".join(cells) + " |")
        return lines

    lines = [
        f"`bench/energy_ablations.py{' --quick' if args.quick else ''}`: rel over the rel of "
        "the solve's own start (the deformation-gradient transfer in the target's frames, still "
        "vertices held), mean (worst) per group; below 1 the springs help. MakeHuman units "
        "between all six ordered body pairs, cross-pose expressions, poses.",
        "",
        "**1. The seed's equilibrium over the whole mesh, a part at a time**",
        "",
        *table(SEED_VARIANTS),
        "",
        "**2. Where it gains (+) or loses (-) against its start**: summed squared error of the "
        "start minus the equilibrium's (dm^2), over the vertices whose gradients' largest "
        "ambiguity falls in each band (vertices in brackets)",
        "",
        "| group | " + " | ".join(f"{lo:g}-{hi:g}" for lo, hi in BANDS) + " |",
        "|---|" + "---|" * len(BANDS),
    ]
    for g in groups:
        cells = " | ".join(f"{gain:+.4f} ({count:.0f})" for gain, count in bands[g])
        lines.append(f"| {g} | {cells} |")
    lines += [
        "",
        "**3. The shipped model: springs only around ambiguous gradients**",
        "",
        *table(SHIPPED_VARIANTS),
        "",
        f"Median iterations of the shipped solve: {statistics.median(shipped_its):.0f}.",
    ]
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
