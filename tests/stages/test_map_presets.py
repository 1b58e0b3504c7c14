"""Presets for the conventions studios use, each on a skeleton named as the vendor names it, and the
refusals that say what a skeleton lacks.

The vendor skeletons are built here from the bone lists the vendors publish (VRM's humanoid as
VRoid Studio names it, Xsens MVN's 23 segments, Perception Neuron's and Rokoko's BVH joints,
OptiTrack Motive's segments, MB-Lab's armature), on one humanoid shape in a T-pose; the clip lowers
the arms and bends a knee, so that the map has motion to read the body from.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.gltf import read_gltf, write_glb
from mocap.pipeline import StageContext
from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import StageError
from mocap.pipeline.formats import ReadOptions, WriteOptions
from mocap.pipeline.motion import Motion, SourceInfo
from mocap.pipeline.skeleton import Skeleton
from mocap.stages.map import MapConfig, MapStage, detect_mapping

from ..conftest import DATA, run_cli

# The humanoid: role -> (parent role, offset from it in m), facing +Z, its left +X.
SHAPE = {
    "hips": (None, (0.0, 0.95, 0.0)),
    "spine0": ("hips", (0.0, 0.10, 0.0)),
    "spine1": ("spine0", (0.0, 0.12, 0.0)),
    "spine2": ("spine1", (0.0, 0.12, 0.0)),
    "spine3": ("spine2", (0.0, 0.10, 0.0)),
    "neck": ("spine3", (0.0, 0.10, 0.0)),
    "neck1": ("neck", (0.0, 0.05, 0.0)),
    "head": ("neck1", (0.0, 0.07, 0.0)),
    "L_shoulder": ("spine3", (0.04, 0.06, 0.0)),
    "L_upper_arm": ("L_shoulder", (0.14, 0.0, 0.0)),
    "L_upper_arm_twist": ("L_upper_arm", (0.12, 0.0, 0.0)),
    "L_lower_arm": ("L_upper_arm", (0.28, 0.0, 0.0)),
    "L_hand": ("L_lower_arm", (0.25, 0.0, 0.0)),
    "L_finger": ("L_hand", (0.09, 0.0, 0.0)),
    "L_thumb": ("L_hand", (0.03, 0.0, 0.04)),
    "L_upper_leg": ("hips", (0.09, -0.05, 0.0)),
    "L_upper_leg_twist": ("L_upper_leg", (0.0, -0.2, 0.0)),
    "L_lower_leg": ("L_upper_leg", (0.0, -0.42, 0.0)),
    "L_foot": ("L_lower_leg", (0.0, -0.40, 0.0)),
    "L_toe": ("L_foot", (0.0, -0.06, 0.13)),
}
# Vendor -> role -> joint name ("{L}"/"{Left}" stand for the side); roles a vendor has no joint
# for are left out (their children hang from the role's parent).
VENDORS: dict[str, dict[str, str]] = {
    "vroid": {"hips": "J_Bip_C_Hips", "spine0": "J_Bip_C_Spine", "spine2": "J_Bip_C_Chest", "spine3": "J_Bip_C_UpperChest", "neck": "J_Bip_C_Neck",
              "head": "J_Bip_C_Head", "L_shoulder": "J_Bip_{L}_Shoulder", "L_upper_arm": "J_Bip_{L}_UpperArm", "L_lower_arm": "J_Bip_{L}_LowerArm",
              "L_hand": "J_Bip_{L}_Hand", "L_finger": "J_Bip_{L}_Middle1", "L_thumb": "J_Bip_{L}_Thumb1", "L_upper_leg": "J_Bip_{L}_UpperLeg",
              "L_lower_leg": "J_Bip_{L}_LowerLeg", "L_foot": "J_Bip_{L}_Foot", "L_toe": "J_Bip_{L}_ToeBase"},
    "xsens_mvn": {"hips": "Pelvis", "spine0": "L5", "spine1": "L3", "spine2": "T12", "spine3": "T8", "neck": "Neck", "head": "Head",
                  "L_shoulder": "{Left}Shoulder", "L_upper_arm": "{Left}UpperArm", "L_lower_arm": "{Left}ForeArm", "L_hand": "{Left}Hand",
                  "L_upper_leg": "{Left}UpperLeg", "L_lower_leg": "{Left}LowerLeg", "L_foot": "{Left}Foot", "L_toe": "{Left}Toe"},
    "neuron": {"hips": "Hips", "spine0": "Spine", "spine1": "Spine1", "spine2": "Spine2", "spine3": "Spine3", "neck": "Neck", "neck1": "Neck1",
               "head": "Head", "L_shoulder": "{Left}Shoulder", "L_upper_arm": "{Left}Arm", "L_lower_arm": "{Left}ForeArm", "L_hand": "{Left}Hand",
               "L_finger": "{Left}HandMiddle1", "L_thumb": "{Left}HandThumb1", "L_upper_leg": "{Left}UpLeg", "L_lower_leg": "{Left}Leg",
               "L_foot": "{Left}Foot"},
    "rokoko": {"hips": "Hips", "spine0": "Spine1", "spine1": "Spine2", "spine2": "Spine3", "spine3": "Spine4", "neck": "Neck", "head": "Head",
               "L_shoulder": "{Left}Shoulder", "L_upper_arm": "{Left}Arm", "L_lower_arm": "{Left}ForeArm", "L_hand": "{Left}Hand",
               "L_upper_leg": "{Left}Thigh", "L_lower_leg": "{Left}Shin", "L_foot": "{Left}Foot", "L_toe": "{Left}Toe"},
    "optitrack": {"hips": "Skeleton001_Hip", "spine0": "Skeleton001_Ab", "spine3": "Skeleton001_Chest", "neck": "Skeleton001_Neck",
                  "head": "Skeleton001_Head", "L_shoulder": "Skeleton001_{L}Shoulder", "L_upper_arm": "Skeleton001_{L}UArm",
                  "L_lower_arm": "Skeleton001_{L}FArm", "L_hand": "Skeleton001_{L}Hand", "L_upper_leg": "Skeleton001_{L}Thigh",
                  "L_lower_leg": "Skeleton001_{L}Shin", "L_foot": "Skeleton001_{L}Foot", "L_toe": "Skeleton001_{L}Toe"},
    "mb_lab": {"hips": "pelvis", "spine0": "spine01", "spine2": "spine02", "spine3": "spine03", "neck": "neck", "head": "head",
               "L_shoulder": "clavicle_{l}", "L_upper_arm": "upperarm_{l}", "L_upper_arm_twist": "upperarm_twist_{l}",
               "L_lower_arm": "lowerarm_{l}", "L_hand": "hand_{l}", "L_finger": "middle00_{l}", "L_thumb": "thumb01_{l}",
               "L_upper_leg": "thigh_{l}", "L_upper_leg_twist": "thigh_twist_{l}", "L_lower_leg": "calf_{l}", "L_foot": "foot_{l}",
               "L_toe": "toes_{l}"},
}


def _name(template: str, side: str) -> str:
    return template.replace("{L}", side).replace("{l}", side).replace("{Left}", {"L": "Left", "R": "Right"}[side])


def vendor_clip(vendor: str, frames: int = 40) -> Motion:
    """A clip on ``vendor``'s skeleton: a T-pose whose arms come down and whose left knee bends."""
    names = VENDORS[vendor]
    flip = np.array([-1.0, 1.0, 1.0])
    joints: list[tuple[str, int, np.ndarray]] = []  # (name, parent index, offset)
    where: dict[str, int] = {}
    for role, (parent, offset) in SHAPE.items():
        if role not in names:
            continue
        for side in ("L", "R") if role.startswith("L_") else ("L",):
            total = np.array(offset, dtype=np.float64)
            up = parent
            while up is not None and up not in names:  # a role the vendor has no joint for folds away
                total = total + np.array(SHAPE[up][1])
                up = SHAPE[up][0]
            total = total * flip if side == "R" else total
            key = f"{side}{role[1:]}" if role.startswith("L_") else role
            parent_key = None if up is None else (f"{side}{up[1:]}" if up.startswith("L_") else up)
            where[key] = len(joints)
            joints.append((_name(names[role], side), -1 if parent_key is None else where[parent_key], total))
    skeleton = Skeleton(names=tuple(j[0] for j in joints), parents=tuple(j[1] for j in joints), offsets_m=np.array([j[2] for j in joints]),
                        end_site_parents=(), end_site_offsets_m=np.zeros((0, 3)))
    t = np.linspace(0.0, 1.0, frames)
    local = rot.identity((frames, len(joints)))
    for side, sign in (("L", -1.0), ("R", 1.0)):  # arms down by 70 degrees, about the forward axis
        local[:, where[f"{side}_upper_arm"]] = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), sign * np.radians(70.0) * t)
    local[:, where["L_upper_leg"]] = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), -np.radians(40.0) * t)
    local[:, where["L_lower_leg"]] = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(60.0) * t)
    root = np.tile(np.array(SHAPE["hips"][1]), (frames, 1))
    return Motion(name=vendor, skeleton=skeleton, frame_time_s=1.0 / 30.0, root_translation_m=root, local_rotations_quat_wxyz=local,
                  source=SourceInfo(format="test", path=f"{vendor}.bvh"))


def _map(motion: Motion) -> dict:  # type: ignore[type-arg]
    out = MapStage().run({"source": motion}, MapConfig(), StageContext(clip=motion.name, input_path=Path(motion.name), warn=lambda _: None))
    return dict(out["mapping"].data)


@pytest.mark.parametrize("vendor", sorted(VENDORS))
def test_each_vendor_skeleton_maps_with_its_preset(vendor: str) -> None:
    clip = vendor_clip(vendor)
    report = _map(clip)
    names = VENDORS[vendor]
    assert report["preset"] == vendor and report["confidence"] >= 0.9
    for role, bone in (("L_upper_leg", "left_upper_leg"), ("L_lower_leg", "left_lower_leg"), ("L_upper_arm", "left_upper_arm"),
                       ("L_hand", "left_hand"), ("hips", "hip")):
        assert report["mapped"][bone][0] == _name(names[role], "L"), bone
        if bone.startswith("left"):
            assert report["mapped"][bone.replace("left", "right")][0] == _name(names[role], "R")
    assert report["direction_error_deg"]["mean"] <= 1.0, report["direction_error_deg"]


def test_character_creator_preset_on_the_real_clips() -> None:
    # ../shared/data/bvh_iclone: CMU motion as Character Creator 4 exports it (SOURCES.md).
    from mocap.converters.bvh import read_bvh

    for path in sorted((DATA / "bvh_iclone").glob("*.bvh")):
        mapping, scores = detect_mapping(read_bvh(path)[0].skeleton)
        assert mapping.preset == "character_creator" and scores["character_creator"] == 1.0, path.name


def test_a_vrm_file_is_read_and_maps_with_the_vroid_preset(tmp_path: Path) -> None:
    clip = vendor_clip("vroid")
    glb = tmp_path / "avatar.glb"
    write_glb(clip, glb, WriteOptions())
    vrm = glb.rename(tmp_path / "avatar.vrm")  # a .vrm is a .glb with VRM's extension
    (back,) = read_gltf(vrm, ReadOptions(), lambda _: None)
    assert sorted(back.skeleton.names) == sorted(clip.skeleton.names)
    assert _map(back)["preset"] == "vroid"
    listed = run_cli("inspect", vrm, "--json")
    assert listed.returncode == 0, listed.stderr
    assert json.loads(listed.stdout)["mapping"]["preset"] == "vroid"


def _game_character(elbows: bool = False, knees: bool = False, arms: int = 2) -> Motion:
    """A vendor skeleton cut down: legs of two joints (no knee), arms without elbows, one arm."""
    clip = vendor_clip("rokoko")
    skeleton = clip.skeleton
    drop = set()
    if not knees:
        drop |= {"LeftShin", "RightShin"}
    if not elbows:
        drop |= {"LeftForeArm", "RightForeArm"}
    if arms < 2:
        drop |= {"RightShoulder", "RightArm", "RightForeArm", "RightHand"}
    keep = [j for j, n in enumerate(skeleton.names) if n not in drop]
    # A dropped joint's children hang from its parent, at the offsets the dropped joint added.
    offsets = np.asarray(skeleton.offsets_m)
    parents, new_offsets = [], []
    for j in keep:
        p, offset = skeleton.parents[j], offsets[j].copy()
        while p >= 0 and p not in keep:
            offset += offsets[p]
            p = skeleton.parents[p]
        parents.append(keep.index(p) if p >= 0 else -1)
        new_offsets.append(offset)
    cut = Skeleton(names=tuple(skeleton.names[j] for j in keep), parents=tuple(parents), offsets_m=np.array(new_offsets), end_site_parents=(),
                   end_site_offsets_m=np.zeros((0, 3)))
    local = np.asarray(clip.local_rotations_quat_wxyz)[:, keep]
    return Motion(name="game", skeleton=cut, frame_time_s=clip.frame_time_s, root_translation_m=clip.root_translation_m,
                  local_rotations_quat_wxyz=local, source=clip.source)


@pytest.mark.parametrize(
    ("cut", "reasons"),
    [
        ({"knees": False, "elbows": True}, ["legs have 2 joints from hip to foot (no knee)"]),
        ({"knees": False, "elbows": False}, ["legs have 2 joints from hip to foot (no knee)", "arms have 2 joints from shoulder to hand (no elbow)"]),
        ({"knees": True, "elbows": True, "arms": 1}, ["one arm chain only"]),
    ],
)
def test_refusals_name_what_is_missing_and_the_nearest_preset(cut: dict[str, object], reasons: list[str]) -> None:
    motion = _game_character(**cut)  # type: ignore[arg-type]
    with pytest.raises(StageError) as raised:
        _map(motion)
    message = str(raised.value)
    assert message.startswith("map: not a humanoid skeleton: ")
    for reason in reasons:
        assert reason in message, message
    assert "spine going up" not in message
    # The names are Rokoko's: the refusal says which preset came nearest and what it did not find.
    assert "nearest preset: rokoko" in message and "not found: " in message, message
    assert "\n" not in message
