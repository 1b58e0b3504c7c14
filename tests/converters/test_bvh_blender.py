"""Blender's own BVH importer (PyPI ``bpy``) as an independent oracle: on every frame, the world
joint positions it computes from the original files and from the files `mocap run` wrote equal ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline.kinematics import forward_kinematics

from ..conftest import BVH_DIR, BVH_FILES, run_cli

pytestmark = pytest.mark.bpy

# Blender stores transforms in float32: about 1e-7 relative, so allow 0.1 mm on paths of metres.
TOLERANCE_M = 1e-4


def blender_positions(path: Path, names: tuple[str, ...]) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` in the file's own units and axes, per Blender."""
    import bpy  # the oracle: a hard requirement of this test module (installed by make test)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(
        filepath=str(path), target="ARMATURE", global_scale=1.0, frame_start=1, use_fps_scale=False,
        update_scene_fps=False, update_scene_duration=True, use_cyclic=False, rotate_mode="NATIVE",
        axis_forward="-Z", axis_up="Y",
    )
    (armature,) = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    start, end = (int(round(v)) for v in armature.animation_data.action.frame_range)
    bones = [armature.pose.bones[n] for n in names]
    world = armature.matrix_world
    out = np.empty((end - start + 1, len(names), 3))
    for i, frame in enumerate(range(start, end + 1)):
        bpy.context.scene.frame_set(frame)
        for j, bone in enumerate(bones):
            head = world @ bone.head
            out[i, j] = (head.x, head.z, -head.y)  # Blender Z-up back to the file's Y-up
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("blender") / "out"
    result = run_cli("run", BVH_DIR, "-o", out, "--no-cache", "--set", 'pipeline.stages=["import","export"]')
    assert result.returncode == 0, result.stderr
    return out


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_blender_agrees_with_our_reader_and_writer(path: Path, exported: Path) -> None:
    (motion,) = read_bvh(path)
    ours, _ = forward_kinematics(motion)
    names = motion.skeleton.names
    scale = motion.source.meters_per_unit
    original = blender_positions(path, names) * scale
    written = blender_positions(exported / path.stem / f"{path.stem}.bvh", names) * scale
    assert original.shape == written.shape == ours.shape  # every frame, every joint
    assert np.abs(original - ours).max() < TOLERANCE_M
    assert np.abs(written - ours).max() < TOLERANCE_M
    # The comparison is not vacuous: the clip moves by far more than the tolerance.
    assert np.ptp(ours[:, 0], axis=0).max() > 100 * TOLERANCE_M
