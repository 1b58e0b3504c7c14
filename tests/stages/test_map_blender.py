"""Blender as the oracle of the map stage: bone directions measured on Blender's import of each
source file and of the rig BVH that `mocap run` wrote for it (import -> map -> export)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ..conftest import BVH_DIR, BVH_FILES, DATA, run_cli

pytestmark = pytest.mark.bpy

# rig bone -> (start joint's rig bone, end joint's rig bone); None as the end: the bone's tail
# (its end site), as Blender's BVH importer places it.
SEGMENTS = {
    "spine": ("hip", "neck"),
    "neck": ("neck", None),
    "left_upper_arm": ("left_upper_arm", "left_lower_arm"),
    "left_lower_arm": ("left_lower_arm", "left_hand"),
    "right_upper_arm": ("right_upper_arm", "right_lower_arm"),
    "right_lower_arm": ("right_lower_arm", "right_hand"),
    "left_upper_leg": ("left_upper_leg", "left_lower_leg"),
    "left_lower_leg": ("left_lower_leg", "left_foot"),
    "right_upper_leg": ("right_upper_leg", "right_lower_leg"),
    "right_lower_leg": ("right_lower_leg", "right_foot"),
}


def blender_points(path: Path, heads: list[str], tails: list[str], fps: float = 0.0, frames: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """World head positions of ``heads`` and tail positions of ``tails`` per frame, Blender's axes,
    with Blender's own importer for the file's format."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if fps:
        bpy.context.scene.render.fps = int(round(fps))
    if path.suffix == ".bvh":
        bpy.ops.import_anim.bvh(filepath=str(path), target="ARMATURE", global_scale=1.0, frame_start=1, use_fps_scale=False,
                                update_scene_fps=False, update_scene_duration=True, rotate_mode="NATIVE")
    elif path.suffix == ".fbx":
        bpy.ops.import_scene.fbx(filepath=str(path), ignore_leaf_bones=False, automatic_bone_orientation=False, anim_offset=1.0)
    else:
        bpy.ops.import_scene.gltf(filepath=str(path), bone_heuristic="TEMPERANCE")
    armature = max((o for o in bpy.context.scene.objects if o.type == "ARMATURE"), key=lambda a: len(a.pose.bones))
    start, end = (int(round(v)) for v in armature.animation_data.action.frame_range)
    if frames:  # the take's span, which may run past the last key (Kenney's: 21 frames, keys to 16)
        end = start + frames - 1
    world = armature.matrix_world

    def bone(name: str):  # type: ignore[no-untyped-def]
        return armature.pose.bones.get(name) or armature.pose.bones[name.replace("joint", "Node_")]

    h = np.empty((end - start + 1, len(heads), 3))
    t = np.empty((end - start + 1, len(tails), 3))
    for i, frame in enumerate(range(start, end + 1)):
        bpy.context.scene.frame_set(frame)
        for j, name in enumerate(heads):
            h[i, j] = world @ bone(name).head
        for j, name in enumerate(tails):
            t[i, j] = world @ bone(name).tail
    return h, t


@pytest.fixture(scope="module")
def mapped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("map_blender") / "out"
    result = run_cli("run", BVH_DIR, *OTHER, *ICLONE, "-o", out, "--no-cache", "--set", 'pipeline.stages=["import","map","export"]')
    assert result.returncode == 0, result.stderr
    return out


def _directions(path: Path, joint_of: dict[str, str], tail_of: dict[str, str], fps: float = 0.0, frames: int = 0) -> dict[str, np.ndarray]:
    heads = sorted(set(joint_of.values()))
    tails = sorted(set(tail_of.values()))
    h, t = blender_points(path, heads, tails, fps, frames)
    out = {}
    for bone, (a, b) in SEGMENTS.items():
        start = h[:, heads.index(joint_of[a])]
        end = t[:, tails.index(tail_of[a])] if b is None else h[:, heads.index(joint_of[b])]
        out[bone] = end - start
    return out


# Blender reads binary FBX only; the glTF humanoids have unnamed joints (Blender's Node_<n>).
OTHER = [DATA / "fbx" / "07_01_cmu.fbx", DATA / "fbx" / "09_11_cmu.fbx", DATA / "fbx" / "maya_kenney_character_7700_binary.fbx",
         DATA / "gltf" / "CesiumMan.glb", DATA / "gltf" / "RiggedFigure.glb"]
# Character Creator's clips (their zero pose folded, SOURCES.md): held to 2 degrees on the mean and
# 6 on the 95th percentile.
ICLONE = sorted((DATA / "bvh_iclone").glob("*.bvh"))


@pytest.mark.parametrize("path", [*BVH_FILES, *OTHER, *ICLONE], ids=lambda p: p.name)
def test_blender_sees_the_rig_follow_the_source(path: Path, mapped: Path) -> None:
    report = json.loads((mapped / path.stem / "report.json").read_text())["mapping"]
    first = {bone: joints[0] for bone, joints in report["mapped"].items()}
    source_tail = {"neck": report["mapped"]["neck"][-1]}
    motion = json.loads((mapped / path.stem / "report.json").read_text())["motion"]
    skip = report["dropped_leading_frames"]
    source = _directions(path, first, source_tail, motion["fps"], motion["frames"])  # the imported clip's frames
    rig = _directions(mapped / path.stem / f"{path.stem}.bvh", {b: b for b in first}, {"neck": "neck"})
    angles = []
    for bone in SEGMENTS:
        a, b = source[bone][skip:], rig[bone]
        assert a.shape == b.shape, bone
        cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    every = np.concatenate(angles)
    mean, p95 = float(every.mean()), float(np.percentile(every, 95))
    print(f"{path.name}: mean {mean:.2f} deg, p95 {p95:.2f} deg")
    limits = (2.0, 6.0) if path in ICLONE else (3.0, 8.0)
    assert mean <= limits[0] and p95 <= limits[1], (mean, p95)
