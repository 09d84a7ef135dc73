# SPDX-License-Identifier: GPL-3.0-or-later
"""Targets in rest poses no data set has, posed with MakeHuman's rig (bench/rig_families.py).

Each test asserts what a coordinate-invariant transfer must give on one of the three families
the target frames got wrong (issue 18): the source bending above a short turned part, most of
the target turned, a turn of about 12 degrees. Those that still fail are marked so, strictly:
one that starts passing fails the suite until its mark is taken off. A family case the frames
get right is the control that the cases themselves are sound.
"""

import numpy as np
import pytest
from cases import Rig, makehuman
from procedural_meshes import TransferCase
from rig_families import SOURCE_POSES, TARGET_POSES, family_cases

from solver import Transfer

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Rig.available(), reason="needs ../shared/data/makehuman (the rig)"),
]


def family_case(target_pose: str, source_pose: str, target: int = 1) -> TransferCase:
    """Body 0 bent by ``source_pose`` onto body ``target`` standing in ``target_pose``."""
    (case,) = family_cases(
        targets=(target,),
        target_poses={target_pose: TARGET_POSES[target_pose]},
        source_poses={source_pose: SOURCE_POSES[source_pose]},
    )
    return case


def errors(case: TransferCase) -> tuple[float, float]:
    """rel of the stretch transfer and of Sumner and Popovic's world-axis transfer."""
    t = Transfer(case.source_rest, case.target_rest, case.faces)
    ours = case.relative_error(t.solve(case.source_deformed).positions)
    world = t.solve(case.source_deformed, method="deformation_gradient").positions
    return ours, case.relative_error(world)


def bar(world: float) -> float:
    """Where the source bends a part the target holds as the source does, the world-axis
    transfer is right, and a coordinate-invariant one must not lose to it there."""
    return max(1.25 * world, 0.03)


def test_control_an_elbow_bent_on_a_sitting_target_beats_the_world_axes():
    ours, world = errors(family_case("sitting", "elbow"))
    assert ours <= min(bar(world), 0.05)


@pytest.mark.xfail(strict=True, reason="issue 18, family 1: the shrug is taken in the arm's frame")
def test_a_shrug_carries_crossed_forearms_as_they_stand():
    ours, world = errors(family_case("forearms_crossed", "shrug"))
    assert ours <= bar(world)


@pytest.mark.xfail(strict=True, reason="issue 18, family 2: the still legs read as turned")
def test_a_torso_bent_sideways_on_a_twisted_torso_bends_about_the_targets_own_spine():
    ours, world = errors(family_case("torso_twisted_45", "torso_sideways"))
    assert ours <= bar(world)


def test_an_elbow_on_arms_held_12_degrees_lower_bends_about_the_targets_own_elbow():
    # Body 1 stands as body 0 does within a third of a degree (the median of its surface), so
    # its dead zone starts at 3 degrees and the arms' 12 are kept.
    ours, _ = errors(family_case("arms_60_below", "elbow"))
    assert ours <= 0.05  # the family's mean goal; the same-pose control gives 0.0024


def test_a_body_of_another_build_in_the_sources_pose_stands_unturned():
    # Body 2 stands as body 0 does; its build keeps 10 degrees or more on a two-hundredth of
    # its surface through its own dead zone, which is build, not a pose: the world-axis
    # transfer to the bit, without the frames' cost.
    (case,) = [c for c in makehuman(targets=(2,), expressions=False) if "walk" in c.name]
    local = Transfer(case.source_rest, case.target_rest, case.faces).solve(case.source_deformed)
    assert local.info.turned_triangles == 0
    world = Transfer(case.source_rest, case.target_rest, case.faces, frames="world")
    assert np.array_equal(local.positions, world.solve(case.source_deformed).positions)


@pytest.mark.xfail(strict=True, reason="issue 18, family 3: a build 5 degrees apart")
def test_an_elbow_on_arms_12_degrees_lower_on_a_body_of_another_build():
    # Body 2's surface reads 5 degrees off body 0's where both stand alike: its dead zone
    # starts at 8 degrees, and what it keeps of the arms' 12 covers too little of the body
    # for the target to count as turned.
    ours, _ = errors(family_case("arms_60_below", "elbow", target=2))
    assert ours <= 0.05
