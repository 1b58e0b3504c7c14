"""Blender's FBX importer (PyPI ``bpy``) as an independent oracle of the FBX reader: on every frame,
the world joint positions it computes equal ours (Blender reads binary FBX only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.converters.fbx import read_fbx
from mocap.pipeline.kinematics import forward_kinematics

from ..conftest import DATA

pytestmark = pytest.mark.bpy

BINARY = [p for p in sorted((DATA / "fbx").glob("*.fbx")) if not p.read_bytes()[:20].startswith(b"; FBX")]
TOLERANCE_M = 1e-4


@pytest.mark.parametrize("path", BINARY, ids=lambda p: p.name)
def test_blender_agrees_with_our_fbx_reader(path: Path) -> None:
    import bpy

    (motion,) = read_fbx(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = int(round(motion.fps))
    bpy.ops.import_scene.fbx(filepath=str(path), ignore_leaf_bones=False, automatic_bone_orientation=False, anim_offset=0.0)
    armature = max((o for o in bpy.context.scene.objects if o.type == "ARMATURE"), key=lambda a: len(a.pose.bones))
    names = motion.skeleton.names
    assert all(n in armature.pose.bones for n in names)
    ours = forward_kinematics(motion)[0]
    # Blender reads the declared unit; mocap replaced an implausible one (the CMU files): scale by that.
    factor = motion.source.meters_per_unit / motion.source.extras["declared_meters_per_unit"]
    worst = 0.0
    for frame in range(motion.num_frames):
        bpy.context.scene.frame_set(frame)
        theirs = np.array([tuple(armature.matrix_world @ armature.pose.bones[n].head) for n in names])
        theirs = np.stack((theirs[:, 0], theirs[:, 2], -theirs[:, 1]), axis=1) * factor  # Blender's Z-up to +Y up
        worst = max(worst, float(np.abs(theirs - ours[frame]).max()))
    print(f"{path.name}: largest difference {worst * 1e6:.2f} um over {motion.num_frames} frames")
    assert worst <= TOLERANCE_M
    assert float(np.ptp(ours, axis=0).max()) > 100 * TOLERANCE_M  # some joint moves by far more than the tolerance
