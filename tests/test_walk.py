"""The authored reference walk (configs/motions/walk.bvh) is a believable walk on the rig."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import rotations as rot
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.rig import load_rig

WALK = Path(__file__).parents[1] / "configs" / "motions" / "walk.bvh"
HEEL = np.array([0.0, -0.075, 0.0])  # under the ankle, in the foot's frame
TOE = np.array([0.0, -0.075, 0.129904])  # the foot's end site
ON_GROUND_M = 0.005


@pytest.fixture(scope="module")
def walk():  # type: ignore[no-untyped-def]
    (motion,) = read_bvh(WALK)
    pos, wrot = forward_kinematics(motion)
    return motion, pos, wrot


def sole(walk, side: str) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    motion, pos, wrot = walk
    j = motion.skeleton.names.index(f"{side}_foot")
    return pos[:, j] + rot.rotate(wrot[:, j], HEEL), pos[:, j] + rot.rotate(wrot[:, j], TOE)


def test_is_on_the_rig_skeleton_in_meters(walk) -> None:  # type: ignore[no-untyped-def]
    motion, _, _ = walk
    rig = load_rig().skeleton()
    assert motion.skeleton.names == rig.names and motion.skeleton.parents == rig.parents
    np.testing.assert_allclose(motion.skeleton.offsets_m, rig.offsets_m, atol=1e-9)
    assert motion.source.units == "m"


def test_walks_forward_along_z_for_at_least_six_seconds(walk) -> None:  # type: ignore[no-untyped-def]
    motion, pos, _ = walk
    assert motion.duration_s >= 6.0
    hip = pos[:, 0]
    assert hip[-1, 2] - hip[0, 2] > 5.0
    assert np.all(np.diff(hip[:, 2]) > 0)  # never stops or steps back
    assert np.abs(hip[:, 0]).max() < 0.05  # stays on its line


@pytest.mark.parametrize("side", ["left", "right"])
def test_each_foot_plants_still_and_lifts(walk, side: str) -> None:  # type: ignore[no-untyped-def]
    motion, pos, _ = walk
    dt = float(motion.frame_time_s)
    heel, toe = sole(walk, side)
    down = (heel[:, 1] < ON_GROUND_M) & (toe[:, 1] < ON_GROUND_M)
    assert 0.45 < down.mean() < 0.75  # stance is most of the cycle
    lifts = np.flatnonzero(down[:-1] & ~down[1:])
    assert len(lifts) >= 5  # several steps
    ankle = pos[:, motion.skeleton.names.index(f"{side}_foot")]
    assert ankle[:, 1].max() - ankle[:, 1].min() > 0.05  # the foot clears the ground in swing
    still = down[1:] & down[:-1]
    for point in (heel, toe, ankle):
        speed = np.linalg.norm(np.diff(point, axis=0), axis=1) / dt
        assert speed[still].max() < 0.02  # stance feet do not slide: under 2 cm/s
    assert min(heel[:, 1].min(), toe[:, 1].min()) > -0.001  # never below the ground


def test_feet_alternate_and_arms_swing_against_the_legs(walk) -> None:  # type: ignore[no-untyped-def]
    motion, pos, _ = walk
    names = motion.skeleton.names
    left_down = sole(walk, "left")[0][:, 1] < ON_GROUND_M
    right_down = sole(walk, "right")[0][:, 1] < ON_GROUND_M
    assert np.all(left_down | right_down)  # a walk: always a foot on the ground
    assert (left_down & right_down).mean() < 0.35
    hip_z = pos[:, 0, 2]
    for side in ("left", "right"):
        hand = pos[:, names.index(f"{side}_hand"), 2] - hip_z
        foot = pos[:, names.index(f"{side}_foot"), 2] - hip_z
        assert np.corrcoef(hand, foot)[0, 1] < -0.5
        assert np.ptp(hand) > 0.1
