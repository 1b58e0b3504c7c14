"""The glTF writer: every skeleton of the corpus and the rig as GLB and as .gltf + .bin, checked by
the Khronos glTF Validator, read back by mocap's reader, and opened by Blender's importer (``bpy``)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.fbx import read_fbx
from mocap.converters.gltf import read_gltf
from mocap.converters.gltf.write import _vertices, write_glb, write_gltf
from mocap.pipeline import ReadOptions, StageContext, WriteOptions
from mocap.pipeline.kinematics import forward_kinematics, skinned_vertices
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

from ..conftest import DATA, REPO, run_cli

TOLERANCE_M = 1e-4
SOURCES = sorted([*DATA.glob("bvh/*.bvh"), *DATA.glob("fbx/*.fbx"), *DATA.glob("gltf/*.glb"), REPO / "configs" / "motions" / "walk.bvh"])
VALIDATOR = REPO / "tests" / "tools" / "gltf_validate.js"
NODE_MODULES = REPO / ".venv" / "node" / "node_modules"
KENNEY = DATA / "fbx" / "maya_kenney_character_7700_binary.fbx"


def first_clip(path: Path):  # type: ignore[no-untyped-def]
    return reader_for(path)(path, ReadOptions(), lambda _: None)[0]


def validate(path: Path) -> dict:
    """The Khronos validator's report on ``path`` (installed by ``make test`` under .venv/node)."""
    if not (NODE_MODULES / "gltf-validator").is_dir():
        raise RuntimeError(f"the glTF validator is not installed in {NODE_MODULES}; run `make test`")
    done = subprocess.run(["node", str(VALIDATOR), str(path)], capture_output=True, text=True, env={**os.environ, "NODE_PATH": str(NODE_MODULES)}, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def joints_by_name(motion, names):  # type: ignore[no-untyped-def]
    return forward_kinematics(motion)[0][:, [motion.skeleton.index(n) for n in names]]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_every_skeleton_writes_a_valid_glb_that_reads_back(path: Path, tmp_path: Path) -> None:
    motion = first_clip(path)
    out = write_glb(motion, tmp_path / "out.glb")[0]
    report = validate(out)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"][:5]
    info = report["info"]
    assert info["animationCount"] == 1 and info["hasSkins"] and info["drawCallCount"] >= 1 and info["totalTriangleCount"] > 0
    (back,) = read_gltf(out)
    assert sorted(back.skeleton.names) == sorted(motion.skeleton.names) and back.num_frames == motion.num_frames
    names = motion.skeleton.names
    assert float(np.abs(joints_by_name(back, names) - joints_by_name(motion, names)).max()) <= 1e-5


def test_gltf_with_its_bin_beside_it_is_valid(tmp_path: Path) -> None:
    motion = first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh")
    written = write_gltf(motion, tmp_path / "walk.gltf")
    assert [p.name for p in written] == ["walk.gltf", "walk.bin"]
    assert json.loads(written[0].read_text())["buffers"][0]["uri"] == "walk.bin"
    report = validate(written[0])
    assert report["issues"]["numErrors"] == 0 and report["info"]["resources"][0]["uri"] == "walk.bin"


def test_the_rig_gets_a_capsule_body_with_the_rigs_radii(tmp_path: Path) -> None:
    path = DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh"
    context = StageContext(clip=path.stem, input_path=path, warn=lambda _: None)
    rig = MapStage().run({"source": first_clip(path)}, MapConfig(), context)["rig"]
    out = write_glb(rig, tmp_path / "rig.glb")[0]
    assert validate(out)["issues"]["numErrors"] == 0
    document = json.loads(out.read_bytes()[20 : 20 + int.from_bytes(out.read_bytes()[12:16], "little")])
    position = document["accessors"][document["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    low, high = np.array(position["min"]), np.array(position["max"])
    assert 1.6 <= high[1] - low[1] <= 2.0  # a body about as tall as the rig (1.7-1.8 m with its head)


def test_other_units_and_z_up_are_declined_with_a_warning(tmp_path: Path) -> None:
    motion = first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh")
    warnings: list[str] = []
    write_glb(motion, tmp_path / "out.glb", WriteOptions(units="cm", up_axis="z"), warnings.append)
    assert any("meters by definition" in w for w in warnings) and any("+Y up by definition" in w for w in warnings)


def test_the_pipeline_writes_glb_and_gltf(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_cli("run", REPO / "configs" / "motions" / "walk.bvh", "-o", out, "--no-cache", "--set", 'stages.export.formats=["glb","gltf"]')
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (out / "walk").iterdir() if not p.name.startswith("report.")) == ["walk.bin", "walk.glb", "walk.gltf"]
    for name in ("walk.glb", "walk.gltf"):
        assert validate(out / "walk" / name)["issues"]["numErrors"] == 0


@pytest.mark.bpy
@pytest.mark.parametrize("path", [DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh", DATA / "fbx" / "07_01_cmu.fbx", DATA / "gltf" / "CesiumMan.glb", KENNEY], ids=lambda p: p.name)
def test_blender_opens_our_glb_with_the_same_joints(path: Path, tmp_path: Path) -> None:
    import bpy

    motion = first_clip(path)
    out = write_glb(motion, tmp_path / "out.glb")[0]
    armature = blender_import(out, motion.fps)
    assert any(o.type == "MESH" for o in bpy.context.scene.objects)
    names = motion.skeleton.names
    ours = forward_kinematics(motion)[0]
    start = int(armature.animation_data.action.frame_range[0])
    worst = 0.0
    for frame in range(motion.num_frames):
        bpy.context.scene.frame_set(start + frame)
        theirs = np.array([tuple(armature.matrix_world @ armature.pose.bones[n].head) for n in names])
        theirs = np.stack((theirs[:, 0], theirs[:, 2], -theirs[:, 1]), axis=1)
        worst = max(worst, float(np.abs(theirs - ours[frame]).max()))
    print(f"{path.name}: Blender's glTF import is {worst * 1e6:.2f} um from our motion")
    assert worst <= TOLERANCE_M


@pytest.mark.bpy
def test_blender_skins_the_kenney_glb_as_we_do(tmp_path: Path) -> None:
    import bpy

    (motion,) = read_fbx(KENNEY)
    out = write_glb(motion, tmp_path / "kenney.glb")[0]
    armature = blender_import(out, motion.fps)
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name == motion.mesh.name]  # (Blender adds an Icosphere bone shape)
    source = _vertices(motion.mesh)[0]  # the source vertex of each glTF vertex
    assert len(obj.data.vertices) == len(source)
    ours = skinned_vertices(motion)
    theirs = blender_skinned(obj, armature, motion.num_frames)
    worst = float(np.abs(theirs - ours[:, source]).max())
    print(f"Kenney GLB: Blender's skinning is {worst * 1e6:.2f} um from ours")
    assert float(np.ptp(ours, axis=0).max()) > 0.5 and worst <= TOLERANCE_M


def blender_import(path: Path, fps: float):  # type: ignore[no-untyped-def]
    """Blender's glTF import of ``path`` into an empty scene at the clip's rate; the armature."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = int(round(fps))  # the importer places keys on the scene's frames
    bpy.ops.import_scene.gltf(filepath=str(path))
    return next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")


CESIUM = DATA / "gltf" / "CesiumMan.glb"


def test_cesiumman_on_its_own_skeleton_comes_back_textured_with_the_new_motion(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_cli("run", CESIUM, "-o", out, "--no-cache", "--set", 'stages.export.formats=["glb"]', "--set", "stages.export.skeleton=source")
    assert result.returncode == 0, result.stderr
    written = out / CESIUM.stem / f"{CESIUM.stem}.glb"
    report = validate(written)
    assert report["issues"]["numErrors"] == 0 and report["info"]["hasTextures"] and report["info"]["hasSkins"]
    (back,) = read_gltf(written)
    (original,) = read_gltf(CESIUM)
    assert back.mesh.images == original.mesh.images and back.mesh.num_vertices == original.mesh.num_vertices
    assert float(np.abs(back.mesh.uvs - original.mesh.uvs).max()) <= 1e-6
    names = original.skeleton.names
    moved = float(np.abs(joints_by_name(back, names) - joints_by_name(original, names)).max())
    assert moved > 0.005  # the simulated motion, not the source's
    assert json.loads((out / CESIUM.stem / "report.json").read_text())["tracking"]["fall"] is None


@pytest.mark.bpy
@pytest.mark.parametrize("written", [False, True], ids=["original", "pipeline"])
def test_blender_skins_cesiumman_as_we_do_and_shows_its_texture(written: bool, tmp_path: Path) -> None:
    import bpy

    path = CESIUM
    if written:
        out = tmp_path / "out"
        assert run_cli("run", CESIUM, "-o", out, "--no-cache", "--set", 'stages.export.formats=["glb"]', "--set", "stages.export.skeleton=source").returncode == 0
        path = out / CESIUM.stem / f"{CESIUM.stem}.glb"
    (motion,) = read_gltf(path)
    armature = blender_import(path, motion.fps)
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name == motion.mesh.name]
    textures = [n for m in obj.data.materials for n in m.node_tree.nodes if n.type == "TEX_IMAGE" and n.image is not None]
    assert textures and tuple(textures[0].image.size) == (1024, 1024)  # CesiumMan.jpg, decoded by Blender
    ours = skinned_vertices(motion)
    theirs = blender_skinned(obj, armature, motion.num_frames)
    assert theirs.shape == ours.shape
    worst = float(np.abs(theirs - ours).max())
    print(f"CesiumMan ({'pipeline' if written else 'original'}): Blender's skinning is {worst * 1e6:.2f} um from ours")
    assert worst <= TOLERANCE_M


def blender_skinned(obj, armature, frames: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """World vertices ``(F, V, 3)`` of Blender's skinned ``obj`` on each frame of the take, +Y up."""
    import bpy

    start = int(armature.animation_data.action.frame_range[0])
    out = []
    for frame in range(frames):
        bpy.context.scene.frame_set(start + frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.array([tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices])
        evaluated.to_mesh_clear()
        out.append(np.stack((co[:, 0], co[:, 2], -co[:, 1]), axis=1))
    return np.array(out)
