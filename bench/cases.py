# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark cases: procedural bent tubes and the shared real meshes (when present)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procedural_meshes import TransferCase, bent_tube_case  # noqa: E402

from solver import Polygons  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"


def procedural(sizes=(10_000, 50_000, 200_000)) -> list[TransferCase]:
    return [bent_tube_case(n) for n in sizes]


def makehuman(targets=(1, 2), poses=True, expressions=True) -> list[TransferCase]:
    """Body 0 onto bodies ``targets``; references are the target's own pose / sculpt."""
    path = SHARED / "makehuman" / "makehuman_dev.npz"
    if not path.exists():
        return []
    d = np.load(path)
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    rest = d["rest"].astype(np.float64)
    out = []
    for k in targets:
        if poses:
            for p, name in enumerate(d["pose_names"]):
                out.append(
                    TransferCase(
                        f"makehuman {name} 0->{k}",
                        rest[0],
                        d["posed"][0, p],
                        rest[k],
                        d["posed"][k, p],
                        faces,
                    )
                )
        if expressions:
            for u, name in enumerate(d["unit_names"]):
                out.append(
                    TransferCase(
                        f"makehuman {name} 0->{k}",
                        rest[0],
                        d["expr"][0, u],
                        rest[k],
                        d["expr"][k, u],
                        faces,
                        expression=True,
                    )
                )
    return out


def ict(subjects=(0, 2), expressions=None) -> list[TransferCase]:
    """ICT neutral onto subjects; the reference is the linear model's own answer."""
    path = SHARED / "ict_facekit" / "ict_family.npz"
    if not path.exists():
        return []
    d = np.load(path)
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    names = list(d["expr_names"])
    chosen = range(len(names)) if expressions is None else expressions
    out = []
    for k in subjects:
        for j in chosen:
            out.append(
                TransferCase(
                    f"ict {names[j]} ->{d['subject_names'][k]}",
                    d["neutral"],
                    d["expr_meshes_on_neutral"][j],
                    d["subjects"][k],
                    d["gt_subject_expr"][k, j],
                    faces,
                    expression=True,
                )
            )
    return out


CROSSPOSE_GROUPS = ("pose", "expr", "control")


def crosspose(group: str, indices=None) -> list[TransferCase]:
    """Targets standing in another rest pose than the source (makehuman_crosspose_dev.npz):
    ``group`` is "pose", "expr" (expressions on a lowered, turned head) or "control" (the
    source's own rest pose)."""
    path = SHARED / "makehuman" / "makehuman_crosspose_dev.npz"
    if not path.exists():
        return []
    d = np.load(path)
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    names = d[f"{group}_names"]
    chosen = range(len(names)) if indices is None else indices
    return [
        TransferCase(
            f"crosspose {group} {names[i]}",
            *(d[f"{group}_{key}"][i].astype(np.float64) for key in ("S", "Sd", "T", "GT")),
            faces,
            expression=group == "expr",
        )
        for i in chosen
    ]


# Rest poses and source poses of the rig (makehuman_crosspose_dev.npz's pose_spec_json) put
# together: the source bends a joint above, at or below the target's turned one.
COMPOSED_POSES = (
    ("t_pose", "torso_bend"),
    ("arms_raised_front", "torso_bend"),
    ("head_down", "torso_bend"),
    ("arms_raised_front", "head_down"),
    ("head_down", "right_arm_lifted"),
    ("t_pose", "knee_left_bent"),
)


def axis_angle(axis, degrees: float) -> np.ndarray:
    """The rotation by ``degrees`` about ``axis`` (Rodrigues), as the rig's pose specs give it."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    angle = np.radians(degrees)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def composed(targets=(1, 2), pairs=COMPOSED_POSES) -> list[TransferCase]:
    """Cross-pose cases posed here with MakeHuman's rig (makehuman_rig_dev.npz): body 0 in
    its rest takes pose B; body k stands in rest pose A; the reference is body k in A, then
    B (each bone's local rotation A after B), all by linear blend skinning with the rig's own
    weights and each body's own joints."""
    base = SHARED / "makehuman"
    paths = [base / n for n in ("makehuman_dev.npz", "makehuman_rig_dev.npz")]
    paths.append(base / "makehuman_crosspose_dev.npz")
    if not all(p.exists() for p in paths):
        return []
    bodies, rig = np.load(paths[0]), np.load(paths[1])
    spec = json.loads(str(np.load(paths[2])["pose_spec_json"]))
    bones = [str(b) for b in rig["bone_names"]]
    parent = rig["bone_parent"]
    weights = np.zeros((len(bodies["rest"][0]), len(bones)))
    np.add.at(weights, (rig["weight_vertex"], rig["weight_bone"]), rig["weight_value"])
    faces = Polygons(bodies["poly_sizes"], bodies["poly_indices"])

    def skin(body: int, points: np.ndarray, *poses: str) -> np.ndarray:
        heads = rig["bone_head"][body].astype(np.float64)
        world: list[np.ndarray] = []
        for b, bone in enumerate(bones):
            local = np.eye(3)
            for pose in poses:
                if bone in spec[pose]:
                    local = local @ axis_angle(*spec[pose][bone])
            m = np.eye(4)
            m[:3, :3] = local
            m[:3, 3] = heads[b] - local @ heads[b]
            world.append(m if parent[b] < 0 else world[parent[b]] @ m)
        blended = np.einsum("vb,bij->vij", weights, np.array(world))
        return np.einsum("vij,vj->vi", blended[:, :3, :3], points) + blended[:, :3, 3]

    source = bodies["rest"][0].astype(np.float64)
    out = []
    for k in targets:
        target = bodies["rest"][k].astype(np.float64)
        for a, b in pairs:
            out.append(
                TransferCase(
                    f"composed {a}+{b} 0->{k}",
                    source,
                    skin(0, source, b),
                    skin(k, target, a),
                    skin(k, target, a, b),
                    faces,
                )
            )
    return out


def case_from_spec(spec: dict) -> TransferCase:
    """Rebuild one case from its JSON description (see :func:`all_specs`)."""
    kind = spec["kind"]
    if kind == "tube":
        return bent_tube_case(spec["vertices"])
    if kind == "makehuman":
        cases = makehuman(
            targets=(spec["target"],),
            poses=spec["group"] == "pose",
            expressions=spec["group"] == "expr",
        )
        return cases[spec["index"]]
    if kind == "ict":
        return ict(subjects=(spec["subject"],), expressions=(spec["index"],))[0]
    if kind == "crosspose":
        return crosspose(spec["group"], (spec["index"],))[0]
    if kind == "composed":
        return composed((spec["target"],), (COMPOSED_POSES[spec["index"]],))[0]
    raise ValueError(f"unknown case kind {kind!r}")


def all_specs(quick: bool = False) -> list[dict]:
    """Every benchmark case as a JSON-able spec; absent shared data leaves its cases out."""
    specs = [
        {"kind": "tube", "vertices": n}
        for n in ((10_000, 50_000) if quick else (10_000, 50_000, 200_000, 400_000))
    ]
    # The seed's Newton-Raphson factorises the full Hessian every iteration: small meshes only.
    specs += [
        {"kind": "tube", "vertices": 2_000, "solver": "newton"},
        {"kind": "tube", "vertices": 2_000},
    ]
    if (SHARED / "makehuman" / "makehuman_dev.npz").exists():
        for target in (1,) if quick else (1, 2):
            specs += [
                {"kind": "makehuman", "target": target, "group": "pose", "index": i}
                for i in range(2)
            ]
            specs += [
                {"kind": "makehuman", "target": target, "group": "expr", "index": i}
                for i in range(2 if quick else 4)
            ]
    if (SHARED / "makehuman" / "makehuman_crosspose_dev.npz").exists():
        sizes = {"pose": 12, "expr": 8, "control": 4}
        for group in CROSSPOSE_GROUPS:
            specs += [
                {"kind": "crosspose", "group": group, "index": i}
                for i in (range(0, sizes[group], 4) if quick else range(sizes[group]))
            ]
    if (SHARED / "makehuman" / "makehuman_rig_dev.npz").exists():
        specs += [
            {"kind": "composed", "target": target, "index": i}
            for target in (1, 2)
            for i in (range(0, len(COMPOSED_POSES), 3) if quick else range(len(COMPOSED_POSES)))
        ]
    if (SHARED / "ict_facekit" / "ict_family.npz").exists():
        for subject in (0,) if quick else (0, 2):
            specs += [
                {"kind": "ict", "subject": subject, "index": i}
                for i in ((0, 5) if quick else range(10))
            ]
    return specs
