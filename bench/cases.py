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


def makehuman_pairs(poses=True, expressions=True) -> list[TransferCase]:
    """Every body onto every other (six ordered pairs): the units and poses of
    :func:`makehuman` with each body as the source in turn, so that no one source's build
    decides a design."""
    path = SHARED / "makehuman" / "makehuman_dev.npz"
    if not path.exists():
        return []
    d = np.load(path)
    faces = Polygons(d["poly_sizes"], d["poly_indices"])
    rest = d["rest"].astype(np.float64)
    out = []
    for s in range(len(rest)):
        for k in range(len(rest)):
            if s == k:
                continue
            if poses:
                for p, name in enumerate(d["pose_names"]):
                    out.append(
                        TransferCase(
                            f"makehuman {name} {s}->{k}",
                            rest[s],
                            d["posed"][s, p],
                            rest[k],
                            d["posed"][k, p],
                            faces,
                        )
                    )
            if expressions:
                for u, name in enumerate(d["unit_names"]):
                    out.append(
                        TransferCase(
                            f"makehuman {name} {s}->{k}",
                            rest[s],
                            d["expr"][s, u],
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


class Rig:
    """MakeHuman's rig and weights (makehuman_rig_dev.npz) with the pose specs of
    makehuman_crosspose_dev.npz: poses the three bodies of makehuman_dev.npz by linear blend
    skinning, each with its own joints, as the data's ``how`` describes. A pose is a spec's
    name or a ``{bone: [axis, degrees]}`` dict; several are composed, the last applied first
    in each bone's rest frame (``A+B`` is ``skin(body, A, B)``)."""

    def __init__(self) -> None:
        base = SHARED / "makehuman"
        self.bodies = np.load(base / "makehuman_dev.npz")
        self.rig = np.load(base / "makehuman_rig_dev.npz")
        self.spec = json.loads(str(np.load(base / "makehuman_crosspose_dev.npz")["pose_spec_json"]))
        self.bones = [str(b) for b in self.rig["bone_names"]]
        self.parent = self.rig["bone_parent"]
        rest = self.bodies["rest"]
        self.weights = np.zeros((len(rest[0]), len(self.bones)))
        np.add.at(
            self.weights,
            (self.rig["weight_vertex"], self.rig["weight_bone"]),
            self.rig["weight_value"],
        )
        self.faces = Polygons(self.bodies["poly_sizes"], self.bodies["poly_indices"])

    @staticmethod
    def available() -> bool:
        names = ("makehuman_dev.npz", "makehuman_rig_dev.npz", "makehuman_crosspose_dev.npz")
        return all((SHARED / "makehuman" / n).exists() for n in names)

    def rest(self, body: int) -> np.ndarray:
        return self.bodies["rest"][body].astype(np.float64)

    def pose(self, name_or_spec, scale: float = 1.0) -> dict:
        """A pose spec, its angles scaled by ``scale`` (a pose a fraction of the way)."""
        spec = self.spec[name_or_spec] if isinstance(name_or_spec, str) else name_or_spec
        return {bone: [axis, degrees * scale] for bone, (axis, degrees) in spec.items()}

    def skin(self, body: int, points: np.ndarray, *poses) -> np.ndarray:
        """``points`` (the body's rest or a sculpt of it) posed by ``poses`` composed."""
        specs = [self.pose(p) for p in poses]
        heads = self.rig["bone_head"][body].astype(np.float64)
        world: list[np.ndarray] = []
        for b, bone in enumerate(self.bones):
            local = np.eye(3)
            for spec in specs:
                if bone in spec:
                    local = local @ axis_angle(*spec[bone])
            m = np.eye(4)
            m[:3, :3] = local
            m[:3, 3] = heads[b] - local @ heads[b]
            world.append(m if self.parent[b] < 0 else world[self.parent[b]] @ m)
        blended = np.einsum("vb,bij->vij", self.weights, np.array(world))
        return np.einsum("vij,vj->vi", blended[:, :3, :3], points) + blended[:, :3, 3]


def composed(targets=(1, 2), pairs=COMPOSED_POSES) -> list[TransferCase]:
    """Cross-pose cases posed here with MakeHuman's rig (:class:`Rig`): body 0 in its rest
    takes pose B; body k stands in rest pose A; the reference is body k in A, then B (each
    bone's local rotation A after B)."""
    if not Rig.available():
        return []
    rig = Rig()
    source = rig.rest(0)
    out = []
    for k in targets:
        target = rig.rest(k)
        for a, b in pairs:
            out.append(
                TransferCase(
                    f"composed {a}+{b} 0->{k}",
                    source,
                    rig.skin(0, source, b),
                    rig.skin(k, target, a),
                    rig.skin(k, target, a, b),
                    rig.faces,
                )
            )
    return out


RATIO_POSES = ("left_elbow_bent", "right_arm_lifted", "knee_left_bent", "torso_bend")
RATIOS = (0.25, 0.5, 1.5)


def ratio_cases(targets=(1, 2), poses=RATIO_POSES, ratios=RATIOS) -> list[TransferCase]:
    """A pose transferred at a ratio against the target posed that fraction of the way
    (every joint's angle scaled): body 0 takes pose B whole, body k is the target, the
    reference is body k in B with its angles times the ratio (:class:`Rig`)."""
    if not Rig.available():
        return []
    rig = Rig()
    source = rig.rest(0)
    out = []
    for k in targets:
        target = rig.rest(k)
        for b in poses:
            for ratio in ratios:
                out.append(
                    TransferCase(
                        f"ratio {b} x{ratio} 0->{k}",
                        source,
                        rig.skin(0, source, b),
                        target,
                        rig.skin(k, target, rig.pose(b, ratio)),
                        rig.faces,
                        ratio=ratio,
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
