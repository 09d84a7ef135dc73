# SPDX-License-Identifier: GPL-3.0-or-later
"""A family of targets in other rest poses, posed here with MakeHuman's rig.

    python bench/rig_families.py                 # every case: this version against Sumner's
    python bench/rig_families.py --targets 1     # one body only (a quick look)
    python bench/rig_families.py --joint-reach 0 --out FILE   # another joint reach
    python bench/rig_families.py --dead-zone 5 10 --out FILE  # another dead zone

Target rest poses no data set here has (sitting, forearms crossed, an arm overhead, arms 30 and
60 degrees below horizontal, the torso twisted 45 degrees, the head tilted to a shoulder) and
source deformations that bend below, at and above the target's turned joints (elbow, wrist,
knee, hip, shrug, torso forward and sideways, spine twist, nod, finger curl, squat, some
together, and large ones: the elbow at 150 degrees, a full squat, a 120-degree twist). A case
is MakeHuman body 0 in its rest, deformed by the source pose B; body k standing in the target
pose A; the reference is body k in A after B (B in each bone's rest frame first, then A), all by
the rig's own linear blend skinning (:class:`cases.Rig`). Every rotation's axis is in world
rest coordinates (+x the character's left, +y up, +z forward), through the bone's rest head.

Run, it prints and writes (``bench/results/rig_families.md``) each case's ``rel`` after a rigid
fit for this version's stretch transfer, its start, and Sumner and Popovic's world-axis
deformation-gradient transfer, the family's mean and the worst ratio to
``max(1.25 x Sumner, 0.03)``, the bar a coordinate-invariant method must clear.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from cases import Rig
from solver_overrides import add_frame_options, apply_frame_options

RESULTS = Path(__file__).resolve().parent / "results" / "rig_families.md"
# The elbows' hinge in the rest pose (perpendicular to the arm in the body's plane): the axis
# makehuman_crosspose_dev's left_elbow_bent turns the left forearm about.
LEFT_HINGE = (-0.7382468102093009, -0.6745306744724375, 0.00012810757517189042)
RIGHT_HINGE = (0.7382468102093009, -0.6745306744724375, 0.00012810757517189042)
FINGERS = ("index", "middle", "ring", "pinky")


def _fingers(degrees: float) -> dict:
    return {f"{finger}_0{k}_l": [LEFT_HINGE, degrees] for finger in FINGERS for k in (1, 2, 3)}


# Target rest poses: {bone: [axis, degrees]}.
TARGET_POSES = {
    "sitting": {
        "thigh_l": [(1, 0, 0), -90.0],
        "thigh_r": [(1, 0, 0), -90.0],
        "calf_l": [(1, 0, 0), 90.0],
        "calf_r": [(1, 0, 0), 90.0],
    },
    "forearms_crossed": {
        "upperarm_l": [(0, 0, 1), -35.0],
        "upperarm_r": [(0, 0, -1), -35.0],
        "lowerarm_l": [(0, 1, 0), -75.0],
        "lowerarm_r": [(0, 1, 0), 75.0],
    },
    "arm_overhead": {"upperarm_l": [(0, 0, 1), 125.0]},
    "arms_30_below": {
        "upperarm_l": [(0, 0, 1), 17.6],
        "upperarm_r": [(0, 0, -1), 17.6],
    },
    "arms_60_below": {
        "upperarm_l": [(0, 0, 1), -12.4],
        "upperarm_r": [(0, 0, -1), -12.4],
    },
    "torso_twisted_45": {"spine_02": [(0, 1, 0), 22.5], "spine_03": [(0, 1, 0), 22.5]},
    "head_tilted": {"neck_01": [(0, 0, 1), 15.0], "head": [(0, 0, 1), 20.0]},
}

# Source deformations.
SOURCE_POSES = {
    "elbow": {"lowerarm_l": [LEFT_HINGE, 75.0]},
    "elbow_150": {"lowerarm_l": [LEFT_HINGE, 150.0]},
    "wrist": {"hand_l": [LEFT_HINGE, 60.0]},
    "knee": {"calf_l": [(1, 0, 0), 70.0]},
    "hip": {"thigh_l": [(1, 0, 0), -50.0]},
    "shrug": {"clavicle_l": [(0, 0, 1), 20.0], "clavicle_r": [(0, 0, -1), 20.0]},
    "torso_forward": {"spine_02": [(1, 0, 0), 20.0], "spine_03": [(1, 0, 0), 15.0]},
    "torso_sideways": {"spine_02": [(0, 0, 1), 15.0], "spine_03": [(0, 0, 1), 10.0]},
    "spine_twist": {"spine_02": [(0, 1, 0), 20.0], "spine_03": [(0, 1, 0), 20.0]},
    "twist_120": {
        "spine_01": [(0, 1, 0), 40.0],
        "spine_02": [(0, 1, 0), 40.0],
        "spine_03": [(0, 1, 0), 40.0],
    },
    "nod": {"neck_01": [(1, 0, 0), 15.0], "head": [(1, 0, 0), 20.0]},
    "finger_curl": _fingers(50.0),
    "squat": {
        "thigh_l": [(1, 0, 0), -60.0],
        "thigh_r": [(1, 0, 0), -60.0],
        "calf_l": [(1, 0, 0), 90.0],
        "calf_r": [(1, 0, 0), 90.0],
    },
    "full_squat": {
        "thigh_l": [(1, 0, 0), -100.0],
        "thigh_r": [(1, 0, 0), -100.0],
        "calf_l": [(1, 0, 0), 140.0],
        "calf_r": [(1, 0, 0), 140.0],
    },
    "shrug_and_elbow": {
        "clavicle_l": [(0, 0, 1), 20.0],
        "clavicle_r": [(0, 0, -1), 20.0],
        "lowerarm_l": [LEFT_HINGE, 75.0],
    },
    "bow_and_knee": {
        "spine_02": [(1, 0, 0), 20.0],
        "spine_03": [(1, 0, 0), 15.0],
        "calf_l": [(1, 0, 0), 70.0],
    },
}


def family_cases(targets=(1, 2), target_poses=None, source_poses=None) -> list:
    """Every target rest pose with every source deformation, onto bodies ``targets``."""
    from procedural_meshes import TransferCase

    if not Rig.available():
        return []
    rig = Rig()
    source = rig.rest(0)
    out = []
    target_poses = TARGET_POSES if target_poses is None else target_poses
    source_poses = SOURCE_POSES if source_poses is None else source_poses
    deformed = {name: rig.skin(0, source, spec) for name, spec in source_poses.items()}
    for k in targets:
        target = rig.rest(k)
        for a, a_spec in target_poses.items():
            standing = rig.skin(k, target, a_spec)
            for b, b_spec in source_poses.items():
                out.append(
                    TransferCase(
                        f"family {a}+{b} 0->{k}",
                        source,
                        deformed[b],
                        standing,
                        rig.skin(k, target, a_spec, b_spec),
                        rig.faces,
                    )
                )
    return out


def bar(sumner: float) -> float:
    """The bar of issue 18: no case worse than max(1.25 x Sumner, 0.03)."""
    return max(1.25 * sumner, 0.03)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--targets", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", default=str(RESULTS))
    add_frame_options(parser)
    args = parser.parse_args()
    from solver import Transfer

    apply_frame_options(args)

    rows = []
    for case in family_cases(targets=tuple(args.targets)):
        start = time.perf_counter()
        t = Transfer(case.source_rest, case.target_rest, case.faces)
        ours = t.solve(case.source_deformed)
        seconds = time.perf_counter() - start
        local = t.solve(case.source_deformed, method="local_deformation_gradient").positions
        sumner = t.solve(case.source_deformed, method="deformation_gradient").positions
        row = (
            case.name,
            case.relative_error(ours.positions),
            case.relative_error(local),
            case.relative_error(sumner),
            ours.info.iterations,
            seconds,
        )
        rows.append(row)
        print(
            f"{row[0]:50s} stretch {row[1]:.4f} start {row[2]:.4f} sumner {row[3]:.4f} "
            f"(bar {bar(row[3]):.4f}){' FAIL' if row[1] > bar(row[3]) else ''}",
            flush=True,
        )
    worst = max(rows, key=lambda r: r[1] / bar(r[3]))
    lines = [
        "Targets in rest poses posed here with the rig (`bench/rig_families.py`): rel after a "
        "rigid fit of this version's stretch transfer, its start (the gradient transfer in the "
        "target's frames) and Sumner and Popovic's world-axis transfer; the bar is "
        "max(1.25 x Sumner, 0.03).",
        "",
        f"Mean rel: stretch {statistics.mean(r[1] for r in rows):.4f}, start "
        f"{statistics.mean(r[2] for r in rows):.4f}, "
        f"Sumner {statistics.mean(r[3] for r in rows):.4f}"
        f"; cases over the bar: {sum(r[1] > bar(r[3]) for r in rows)} of {len(rows)}; worst "
        f"{worst[0]} at {worst[1] / bar(worst[3]):.2f} x its bar. Median seconds, first pose "
        f"from scratch: {statistics.median(r[5] for r in rows):.2f}.",
        "",
        "| case | stretch | start | Sumner | bar | iterations |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r[0]} | {r[1]:.4f} | {r[2]:.4f} | {r[3]:.4f} | {bar(r[3]):.4f} | {r[4]} |"
        for r in rows
    ]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:4]))


if __name__ == "__main__":
    main()
