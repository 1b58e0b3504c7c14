"""The binary FBX 7.4 writer: read back by ufbx and by Blender's FBX importer (``bpy``), on every
skeleton of the corpus, on the rig, and from the pipeline."""

from __future__ import annotations

import json
import struct
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.fbx import read_fbx, write_fbx
from mocap.converters.fbx.write import KTIME_PER_SECOND
from mocap.pipeline import ReadOptions, StageContext, WriteOptions
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

from ..conftest import DATA, REPO, run_cli

TOLERANCE_M = 1e-4
SOURCES = sorted([*DATA.glob("bvh/*.bvh"), *DATA.glob("fbx/*.fbx"), *DATA.glob("gltf/*.glb"), REPO / "configs" / "motions" / "walk.bvh"])


def first_clip(path: Path):  # type: ignore[no-untyped-def]
    return reader_for(path)(path, ReadOptions(), lambda _: None)[0]


def by_name(motion, names):  # type: ignore[no-untyped-def]
    """World joint positions ``(F, J, 3)`` of ``motion`` in the order of ``names``."""
    pos = forward_kinematics(motion)[0]
    return pos[:, [motion.skeleton.index(n) for n in names]]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_ufbx_reads_back_every_skeleton_we_write(path: Path, tmp_path: Path) -> None:
    motion = first_clip(path)
    out = write_fbx(motion, tmp_path / "out.fbx")[0]
    assert out.read_bytes()[:23] == b"Kaydara FBX Binary  \x00\x1a\x00" and struct.unpack("<I", out.read_bytes()[23:27]) == (7400,)
    (back,) = read_fbx(out)
    assert sorted(back.skeleton.names) == sorted(motion.skeleton.names)
    assert back.num_frames == motion.num_frames and back.fps == pytest.approx(motion.fps, rel=1e-4)
    ours, theirs = by_name(motion, motion.skeleton.names), by_name(back, motion.skeleton.names)
    assert float(np.abs(theirs - ours).max()) <= 1e-6


@pytest.mark.parametrize(("up_axis", "units"), [("z", "m"), ("y", "inch"), ("z", "cm")])
def test_axes_and_units_are_declared_so_readers_undo_them(up_axis: str, units: str, tmp_path: Path) -> None:
    motion = first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh")
    out = write_fbx(motion, tmp_path / "out.fbx", WriteOptions(up_axis=up_axis, units=units))[0]  # type: ignore[arg-type]
    (back,) = read_fbx(out, ReadOptions(units="auto"))
    assert back.source.up_axis == up_axis and back.source.units == units
    assert float(np.abs(by_name(back, motion.skeleton.names) - by_name(motion, motion.skeleton.names)).max()) <= 1e-6


def test_key_times_are_ktime_on_whole_frames(tmp_path: Path) -> None:
    # BVH prints 1/120 s as 0.0083333: the FBX takes the whole rate, its keys on KTime frame ticks.
    motion = first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh")
    assert motion.frame_time_s != Fraction(1, 120)
    data = write_fbx(motion, tmp_path / "out.fbx")[0].read_bytes()
    last = (motion.num_frames - 1) * KTIME_PER_SECOND // 120
    assert struct.pack("<q", last) in data
    (back,) = read_fbx(tmp_path / "out.fbx")
    assert back.fps == 120.0


@pytest.mark.bpy
@pytest.mark.parametrize("path", [p for p in SOURCES if p.suffix != ".fbx" or p.read_bytes()[:5] != b"; FBX"], ids=lambda p: p.name)
def test_blender_opens_what_we_write_with_the_same_joints(path: Path, tmp_path: Path) -> None:
    motion = first_clip(path)
    out = write_fbx(motion, tmp_path / "out.fbx")[0]
    worst = blender_worst(out, motion)
    if path.name != "RiggedSimple.glb":  # its only animated joint is a leaf's rotation: no joint moves
        assert float(np.ptp(forward_kinematics(motion)[0], axis=0).max()) > 100 * TOLERANCE_M
    print(f"{path.name}: Blender's import of our FBX is {worst * 1e6:.2f} um from our motion")
    assert worst <= TOLERANCE_M


@pytest.mark.bpy
def test_blender_opens_the_rig_we_write(tmp_path: Path) -> None:
    path = DATA / "fbx" / "07_01_cmu.fbx"
    context = StageContext(clip=path.stem, input_path=path, warn=lambda _: None)
    rig = MapStage().run({"source": first_clip(path)}, MapConfig(), context)["rig"]
    out = write_fbx(rig, tmp_path / "rig.fbx", WriteOptions(up_axis="z"))[0]
    worst = blender_worst(out, rig)
    print(f"rig from 07_01: Blender's import is {worst * 1e6:.2f} um from our motion")
    assert worst <= TOLERANCE_M


@pytest.mark.bpy
@pytest.mark.parametrize("skeleton", ["rig", "source"])
def test_pipeline_fbx_opens_in_blender_like_its_bvh_twin(skeleton: str, tmp_path: Path) -> None:
    # The same run writes FBX and BVH (whose writer Blender's BVH importer checks elsewhere), both
    # in meters: Blender's FBX import must put every joint where the BVH has it.
    path = DATA / "fbx" / "09_11_cmu.fbx"
    out = tmp_path / "out"
    result = run_cli("run", path, "-o", out, "--no-cache", "--set", 'stages.export.formats=["fbx","bvh"]', "--set", f"stages.export.skeleton={skeleton}", "--set", "stages.export.units=m")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["succeeded"] == 1 and sorted(summary["results"][0]["outputs"]) == [f"{path.stem}/{path.stem}.bvh", f"{path.stem}/{path.stem}.fbx"]
    twin = first_clip(out / path.stem / f"{path.stem}.bvh")
    worst = blender_worst(out / path.stem / f"{path.stem}.fbx", twin)
    print(f"pipeline, {skeleton} skeleton: Blender's FBX import is {worst * 1e6:.2f} um from the BVH twin")
    assert worst <= TOLERANCE_M


def blender_worst(fbx: Path, motion) -> float:  # type: ignore[no-untyped-def]
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(fbx), ignore_leaf_bones=False, automatic_bone_orientation=False, anim_offset=0.0)
    armature = max((o for o in bpy.context.scene.objects if o.type == "ARMATURE"), key=lambda a: len(a.pose.bones))
    names = motion.skeleton.names
    assert all(n in armature.pose.bones for n in names)
    ours = forward_kinematics(motion)[0]
    worst = 0.0
    for frame in range(motion.num_frames):
        bpy.context.scene.frame_set(frame)
        theirs = np.array([tuple(armature.matrix_world @ armature.pose.bones[n].head) for n in names])
        theirs = np.stack((theirs[:, 0], theirs[:, 2], -theirs[:, 1]), axis=1)  # Blender's Z-up to +Y up
        worst = max(worst, float(np.abs(theirs - ours[frame]).max()))
    return worst


def renamed(motion):  # type: ignore[no-untyped-def]
    """The clip with non-English joint names (MMD-style Japanese, with a Cyrillic and an accented one)."""
    from mocap.pipeline import Skeleton

    skel = motion.skeleton
    names = tuple(f"骨{i}_左" if i % 3 == 0 else (f"кость{i}" if i % 3 == 1 else f"articulación{i}") for i in range(skel.num_joints))
    skeleton = Skeleton(
        names=names,
        parents=skel.parents,
        offsets_m=skel.offsets_m,
        rest_rotations_quat_wxyz=skel.rest_rotations_quat_wxyz,
        end_site_parents=skel.end_site_parents,
        end_site_offsets_m=skel.end_site_offsets_m,
    )
    return motion.replace(skeleton=skeleton)


def test_non_english_joint_names_are_kept(tmp_path: Path) -> None:
    motion = renamed(first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh"))
    (back,) = read_fbx(write_fbx(motion, tmp_path / "名前.fbx")[0])
    assert sorted(back.skeleton.names) == sorted(motion.skeleton.names)
    assert float(np.abs(by_name(back, motion.skeleton.names) - by_name(motion, motion.skeleton.names)).max()) <= 1e-6


@pytest.mark.bpy
def test_blender_reads_non_english_joint_names(tmp_path: Path) -> None:
    motion = renamed(first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh"))
    assert blender_worst(write_fbx(motion, tmp_path / "names.fbx")[0], motion) <= TOLERANCE_M
