"""The map stage reads the body from its motion, never from the skeleton's zero pose: the same world
motion maps to the same rig motion whatever the rest frames, mirrored motion maps to the mirrored
rig motion, reference poses at the start are dropped, and Character Creator's clips (whose zero
pose is folded) map with their feet, spine and hands within the rig's limits."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import StageContext
from mocap.pipeline import rotations as rot
from mocap.pipeline.kinematics import forward_kinematics, world_positions
from mocap.pipeline.motion import Motion
from mocap.pipeline.skeleton import Skeleton
from mocap.stages.map import MapConfig, MapStage

from ..conftest import BVH_DIR, DATA

ICLONE = sorted((DATA / "bvh_iclone").glob("*.bvh"))


def _map(motion: Motion) -> tuple[Motion, dict]:  # type: ignore[type-arg]
    out = MapStage().run({"source": motion}, MapConfig(), StageContext(clip=motion.name, input_path=Path(motion.name), warn=lambda _: None))
    return out["rig"], dict(out["mapping"].data)


def _rest_rotated(motion: Motion, rng: np.random.Generator) -> Motion:
    """The same world motion on a skeleton whose every joint's rest frame is turned: each bone
    along its local +Y (an arbitrary turn about it too), the inverse baked into the motion."""
    skeleton = motion.skeleton
    offsets = np.asarray(skeleton.offsets_m, dtype=np.float64)
    turns = np.empty((skeleton.num_joints, 4))  # joint j's new frame in its old one
    for j in range(skeleton.num_joints):
        kids = skeleton.children(j)
        along = offsets[kids[0]] if kids and np.linalg.norm(offsets[kids[0]]) > 1e-9 else rng.normal(size=3)
        y = along / np.linalg.norm(along)
        axis = np.cross([0.0, 1.0, 0.0], y)
        angle = np.arccos(np.clip(y[1], -1.0, 1.0))
        to_bone = rot.from_axis_angle(axis / max(np.linalg.norm(axis), 1e-12), np.array(angle)) if np.linalg.norm(axis) > 1e-9 else rot.identity(())
        spin = rot.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array(rng.uniform(-np.pi, np.pi)))
        turns[j] = rot.multiply(to_bone, spin)
    parents = np.asarray(skeleton.parents)
    # New offsets in the parent's new frame; new local rotations keep every world rotation:
    # W'_j = W_j T_j, so L'_j = T_p^-1 L_j T_j.
    new_offsets = offsets.copy()
    new_sites = np.asarray(skeleton.end_site_offsets_m, dtype=np.float64).copy()
    for j in range(1, skeleton.num_joints):
        new_offsets[j] = rot.rotate(rot.conjugate(turns[parents[j]]), offsets[j])
    for i, p in enumerate(skeleton.end_site_parents):
        new_sites[i] = rot.rotate(rot.conjugate(turns[p]), new_sites[i])
    local = np.asarray(motion.local_rotations_quat_wxyz)
    parent_turn = np.where((parents >= 0)[:, None], turns[np.maximum(parents, 0)], rot.identity((skeleton.num_joints,)))
    new_local = rot.multiply(rot.multiply(rot.conjugate(parent_turn)[None], local), turns[None])
    new_local[:, 0] = rot.multiply(local[:, 0], turns[0])
    rotated = Skeleton(names=skeleton.names, parents=skeleton.parents, offsets_m=new_offsets, end_site_parents=skeleton.end_site_parents, end_site_offsets_m=new_sites)
    return motion.replace(skeleton=rotated, local_rotations_quat_wxyz=rot.normalize(new_local))


@pytest.mark.parametrize("path", [BVH_DIR / "cmu_cgspeed_02_01_walk.bvh", BVH_DIR / "mocapbank_sit_stand.bvh", ICLONE[0]], ids=lambda p: p.name)
def test_rotated_rest_frames_map_to_the_same_rig_motion(path: Path) -> None:
    source = read_bvh(path)[0]
    rotated = _rest_rotated(source, np.random.default_rng(7))
    # The construction keeps the world motion (the test's own premise) ...
    assert np.abs(world_positions(rotated) - world_positions(source)).max() < 1e-9
    # ... and turns the zero pose into something that is no standing body.
    zero = world_positions(rotated.replace(local_rotations_quat_wxyz=rot.identity((source.num_frames, source.skeleton.num_joints))))[0]
    assert np.ptp(zero[:, 1]) < 0.9 * np.ptp(world_positions(source)[0][:, 1]) or np.abs(zero - world_positions(source)[0]).max() > 0.2
    a, report_a = _map(source)
    b, report_b = _map(rotated)
    assert report_a["preset"] == report_b["preset"]
    pa, pb = forward_kinematics(a)[0], forward_kinematics(b)[0]
    assert np.abs(pa - pb).max() < 1e-4
    assert report_a["clamped_frames"] == report_b["clamped_frames"]


def _swap_side(name: str) -> str:
    out = re.sub(r"Left|Right", lambda m: {"Left": "Right", "Right": "Left"}[m.group(0)], name)
    if out != name:
        return out
    return re.sub(r"(^|_)([LR])(?=[A-Z_]|$)", lambda m: m.group(1) + {"L": "R", "R": "L"}[m.group(2)], name, count=1)


def _mirrored(motion: Motion) -> Motion:
    """The motion mirrored left to right (x -> -x), with each joint's name on the other side."""
    skeleton = motion.skeleton
    flip = np.array([-1.0, 1.0, 1.0])
    mirrored = Skeleton(
        names=tuple(_swap_side(n) for n in skeleton.names),
        parents=skeleton.parents,
        offsets_m=np.asarray(skeleton.offsets_m) * flip,
        end_site_parents=skeleton.end_site_parents,
        end_site_offsets_m=np.asarray(skeleton.end_site_offsets_m) * flip,
    )
    q = np.asarray(motion.local_rotations_quat_wxyz) * np.array([1.0, 1.0, -1.0, -1.0])  # a reflection's conjugate
    return motion.replace(skeleton=mirrored, root_translation_m=np.asarray(motion.root_translation_m) * flip, local_rotations_quat_wxyz=q)


def _other_side(bone: str) -> str:
    return bone.replace("left", "@").replace("right", "left").replace("@", "right")


@pytest.mark.parametrize("path", [BVH_DIR / "cmu_cgspeed_02_01_walk.bvh", BVH_DIR / "mocapbank_sit_stand.bvh", ICLONE[0], BVH_DIR / "Boxing_Toes.bvh"],
                         ids=lambda p: p.name)
def test_a_mirrored_clip_maps_to_the_mirrored_rig_motion(path: Path) -> None:
    source = read_bvh(path)[0]
    a, report_a = _map(source)
    b, report_b = _map(_mirrored(source))
    names = a.skeleton.names
    swap = [names.index(_other_side(n)) for n in names]
    pa, pb = forward_kinematics(a)[0], forward_kinematics(b)[0]
    assert np.abs(pb - pa[:, swap] * np.array([-1.0, 1.0, 1.0])).max() < 1e-4
    assert report_b["clamped_frames"] == {_other_side(bone): n for bone, n in report_a["clamped_frames"].items()}


def _with_leading_pose(motion: Motion, count: int) -> Motion:
    """The clip with ``count`` frames of a T-pose (every local rotation the identity, on a
    T-posed skeleton) before its first frame, at its first frame's root."""
    f = motion.num_frames
    local = np.concatenate((rot.identity((count, motion.skeleton.num_joints)), np.asarray(motion.local_rotations_quat_wxyz)))
    root = np.concatenate((np.repeat(np.asarray(motion.root_translation_m)[:1], count, axis=0), np.asarray(motion.root_translation_m)))
    assert local.shape[0] == f + count
    return motion.replace(local_rotations_quat_wxyz=local, root_translation_m=root)


def test_three_leading_t_pose_frames_are_all_dropped() -> None:
    # The cgspeed CMU walk's zero pose is a T-pose; its first frame is one already (SOURCES.md).
    source = read_bvh(BVH_DIR / "cmu_cgspeed_02_01_walk.bvh")[0].frames(1)
    rig, report = _map(_with_leading_pose(source, 3))
    assert report["dropped_leading_frames"] == 3 and rig.num_frames == source.num_frames
    plain, _ = _map(source)
    # Blended in from its first real frame: the take maps as it does without the T-pose, but for
    # what the T-pose changes in the reference (the feet's flat line, the neutral spine).
    assert np.abs(forward_kinematics(rig)[0] - forward_kinematics(plain)[0]).max() < 0.05


def test_a_take_without_a_reference_pose_loses_no_frame() -> None:
    for path in (*ICLONE, BVH_DIR / "cmu_3dsmax_131_01_walk.bvh"):
        _, report = _map(read_bvh(path)[0])
        assert report["dropped_leading_frames"] == 0, path.name


@pytest.mark.parametrize("path", ICLONE, ids=lambda p: p.name)
def test_character_creator_clips_map_with_their_preset(path: Path) -> None:
    rig, report = _map(read_bvh(path)[0])
    assert report["preset"] == "character_creator" and report["confidence"] >= 0.9
    assert report["mapped"]["left_upper_leg"][0] == "CC_Base_L_Thigh" and report["mapped"]["right_upper_arm"][0] == "CC_Base_R_Upperarm"
    # (p95: the dance's arm, past its limits, keeps its twist from frame to frame rather than
    # flipping half a turn where another twist points it a little nearer: 4.2 degrees, was 3.6.)
    assert report["direction_error_deg"]["mean"] <= 1.0 and report["direction_error_deg"]["p95"] <= 4.5
    # Helpers (twist and share bones) are folded in, never a bone's end: the foot runs to the toe
    # base, the hand to its fingers' roots (the thumb's left out).
    assert "CC_Base_L_ThighTwist01" in report["mapped"]["left_upper_leg"]
    if any(k in path.name for k in ("walk", "run", "dribble")):
        worst = max(report["clamped_frames"].values(), default=0)
        assert worst <= 0.05 * rig.num_frames, report["clamped_frames"]


def test_the_mapped_walk_keeps_the_stance_feet_still() -> None:
    # Over the frames the source ankle is within 2 cm of its low height, the rig's ankle moves no
    # faster than the source's plus 1 cm/s (mean speed, each side).
    source = read_bvh(DATA / "bvh_iclone" / "cmu_iclone_002_01_walk.bvh")[0]
    rig, report = _map(source)
    skip = report["dropped_leading_frames"]
    src = world_positions(source)[skip:]
    ours = forward_kinematics(rig)[0]
    dt = float(source.frame_time_s)
    names = rig.skeleton.names
    for side in ("left", "right"):
        ankle_src = src[:, source.skeleton.index(report["mapped"][f"{side}_foot"][0])]
        ankle_rig = ours[:, names.index(f"{side}_foot")]
        low = ankle_src[:, 1] <= ankle_src[:, 1].min() + 0.02
        pairs = low[1:] & low[:-1]
        assert pairs.sum() >= 10, side
        speed_src = np.linalg.norm(np.diff(ankle_src, axis=0), axis=1)[pairs].mean() / dt
        speed_rig = np.linalg.norm(np.diff(ankle_rig, axis=0), axis=1)[pairs].mean() / dt
        assert speed_rig <= speed_src + 0.01, (side, speed_src, speed_rig)
