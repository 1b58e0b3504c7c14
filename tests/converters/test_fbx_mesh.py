"""Skinned meshes: read from FBX (ufbx), carried through the pipeline and the
cache, written back into FBX, and skinned by Blender (``bpy``) exactly as mocap skins them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.fbx import read_fbx, write_fbx
from mocap.pipeline import MotionError, ReadOptions, WriteOptions
from mocap.pipeline.artifacts import Clips, decode_artifacts, encode_artifacts
from mocap.pipeline.kinematics import skinned_vertices

from ..conftest import DATA, run_cli

KENNEY = DATA / "fbx" / "maya_kenney_character_7700_binary.fbx"
BOX = DATA / "fbx" / "max_transformed_skin_6100_ascii.fbx"  # a 5-bone chain skinning a box, the mesh node transformed
TOLERANCE_M = 1e-4


@pytest.fixture(scope="module")
def kenney():  # type: ignore[no-untyped-def]
    return read_fbx(KENNEY)[0]


def weight_sums(mesh) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.bincount(mesh.weight_vertex, weights=mesh.weight_value, minlength=mesh.num_vertices)


def test_the_kenney_character_comes_with_its_mesh(kenney) -> None:  # type: ignore[no-untyped-def]
    mesh = kenney.mesh
    # SOURCES.md: 1 skin, 45 clusters; 32 of them carry weights (the IK and control bones carry none).
    assert (mesh.name, mesh.num_vertices, len(mesh.face_sizes), mesh.materials) == ("characterMedium", 804, 826, ("skin",))
    assert len(mesh.skin_joints) == 32 and "HipsCtrl" not in mesh.skin_joints and "LeftFootIK" not in mesh.skin_joints
    assert np.allclose(weight_sums(mesh), 1.0)
    assert mesh.normals is not None and np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0)
    assert mesh.uvs is not None and mesh.uvs.shape == (int(mesh.face_sizes.sum()), 2)
    # The bind pose wraps the skeleton: every bound joint's bind position lies inside the mesh's box.
    low, high = mesh.positions_m.min(axis=0), mesh.positions_m.max(axis=0)
    assert np.all((mesh.bind_world[:, :3, 3] >= low - 1e-6) & (mesh.bind_world[:, :3, 3] <= high + 1e-6))


def test_files_without_a_skin_have_no_mesh_and_the_option_turns_it_off() -> None:
    assert read_fbx(DATA / "fbx" / "07_01_cmu.fbx")[0].mesh is None
    assert read_fbx(KENNEY, ReadOptions(mesh=False))[0].mesh is None


def test_the_ascii_box_reads_its_transformed_skin() -> None:
    (motion,) = read_fbx(BOX)
    mesh = motion.mesh
    assert mesh is not None and mesh.skin_joints == ("Bone001", "Bone002", "Bone003", "Bone004", "Bone005")
    assert np.allclose(weight_sums(mesh), 1.0, atol=1e-6)
    assert float(np.ptp(skinned_vertices(motion), axis=0).max()) > 0.3  # the box bends with the chain


@pytest.mark.parametrize("up_axis", ["y", "z"])
@pytest.mark.parametrize("path", [KENNEY, BOX], ids=lambda p: p.name)
def test_the_mesh_we_write_skins_the_same_when_read_back(path: Path, up_axis: str, tmp_path: Path) -> None:
    (motion,) = read_fbx(path)
    out = write_fbx(motion, tmp_path / "out.fbx", WriteOptions(up_axis=up_axis))[0]  # type: ignore[arg-type]
    (back,) = read_fbx(out)
    assert back.mesh is not None and sorted(back.mesh.skin_joints) == sorted(motion.mesh.skin_joints)
    assert back.mesh.materials == motion.mesh.materials
    assert float(np.abs(back.mesh.positions_m - motion.mesh.positions_m).max()) <= 1e-6
    assert float(np.abs(skinned_vertices(back) - skinned_vertices(motion)).max()) <= 1e-5


def test_the_mesh_survives_the_cache(kenney) -> None:  # type: ignore[no-untyped-def]
    (back,) = decode_artifacts(encode_artifacts({"clips": Clips((kenney,))}))["clips"].motions
    assert back.mesh is not None and back.mesh.skin_joints == kenney.mesh.skin_joints
    assert np.array_equal(skinned_vertices(back), skinned_vertices(kenney))


def test_a_mesh_bound_to_a_missing_joint_is_refused(kenney) -> None:  # type: ignore[no-untyped-def]
    other = read_fbx(DATA / "fbx" / "07_01_cmu.fbx")[0]
    with pytest.raises(MotionError, match="bound to joints the skeleton lacks"):
        other.replace(mesh=kenney.mesh)


def test_a_truncated_skinned_file_is_refused_in_one_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken.fbx"
    broken.write_bytes(KENNEY.read_bytes()[:5000])
    result = run_cli("inspect", broken)
    assert result.returncode == 1 and result.stderr.count("\n") == 1, result.stderr
    assert result.stderr.startswith(f"mocap: error: {broken}: not a readable FBX file")


@pytest.mark.bpy
@pytest.mark.parametrize("source", ["original", "ours-y", "ours-z", "box-ours"])
def test_blender_skins_the_mesh_as_we_do(source: str, tmp_path: Path) -> None:
    path = BOX if source.startswith("box") else KENNEY
    (motion,) = read_fbx(path)
    if source != "original":
        path = write_fbx(motion, tmp_path / "out.fbx", WriteOptions(up_axis="z" if source == "ours-z" else "y"))[0]
    obj, theirs = blender_skinned(path, motion.num_frames)
    assert len(obj.data.vertices) == motion.mesh.num_vertices
    assert {g.name for g in obj.vertex_groups} >= set(motion.mesh.skin_joints)
    assert [m.name for m in obj.data.materials if m] == list(motion.mesh.materials)
    ours = skinned_vertices(motion)
    worst = float(np.abs(theirs - ours).max())
    print(f"{source}: Blender's skinning is {worst * 1e6:.2f} um from ours; vertices travel up to {np.ptp(ours, axis=0).max():.2f} m")
    assert worst <= TOLERANCE_M


@pytest.mark.bpy
def test_the_simulated_kenney_opens_in_blender_with_mesh_armature_weights_and_animation(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_cli("run", KENNEY, "-o", out, "--no-cache", "--set", 'stages.export.formats=["fbx"]', "--set", "stages.export.skeleton=source")
    assert result.returncode == 0, result.stderr
    report = json.loads((out / KENNEY.stem / "report.json").read_text())
    assert report["tracking"]["fall"] is None
    written = out / KENNEY.stem / f"{KENNEY.stem}.fbx"
    (motion,) = read_fbx(written)
    obj, theirs = blender_skinned(written, motion.num_frames)
    import bpy

    armature = obj.find_armature()
    assert armature is not None and [m.type for m in obj.modifiers] == ["ARMATURE"]
    assert armature.animation_data is not None and armature.animation_data.action is not None
    weights = {g.name: 0.0 for g in obj.vertex_groups}
    for vertex in obj.data.vertices:
        for g in vertex.groups:
            weights[obj.vertex_groups[g.group].name] += g.weight
    assert sum(weights.values()) == pytest.approx(motion.mesh.num_vertices, rel=1e-5)  # every vertex fully weighted
    assert bpy.context.scene.render.fps == 24
    ours = skinned_vertices(motion)
    assert float(np.ptp(theirs, axis=0).max()) > 0.5  # the character moves in Blender
    assert float(np.abs(theirs - ours).max()) <= TOLERANCE_M


def blender_skinned(path: Path, frames: int):  # type: ignore[no-untyped-def]
    """The imported mesh object and its skinned world vertices ``(F, V, 3)``, in mocap's axes."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path), ignore_leaf_bones=False, automatic_bone_orientation=False, anim_offset=0.0)
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    out = []
    for frame in range(frames):
        bpy.context.scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.array([tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices])
        evaluated.to_mesh_clear()
        out.append(np.stack((co[:, 0], co[:, 2], -co[:, 1]), axis=1))
    return obj, np.array(out)
