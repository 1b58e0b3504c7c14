"""The glTF reader on every glTF in ../shared/data, malformed files, and its folder boundary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.gltf import read_gltf
from mocap.pipeline import InputError
from mocap.pipeline.kinematics import forward_kinematics, world_positions
from mocap.stages.map import detect_mapping

from ..conftest import DATA, run_cli

GLTF_DIR = DATA / "gltf"
FILES = sorted([*GLTF_DIR.glob("*.glb"), *GLTF_DIR.glob("*/*.gltf")])

# From SOURCES.md: clips with their durations (s, as SOURCES rounds them), joints.
EXPECTED = {
    "CesiumMan.glb": ({"CesiumMan": 2.0}, 19),
    "CesiumMan.gltf": ({"CesiumMan": 2.0}, 19),
    "RiggedFigure.glb": ({"RiggedFigure": 1.25}, 19),  # two keys per channel: sampled at 24 fps, not 0.8
    "RiggedSimple.glb": ({"RiggedSimple": 2.08}, 2),
    "Fox.gltf": ({"Fox@Survey": 3.42, "Fox@Walk": 0.71, "Fox@Run": 1.16}, 24),
}


def test_every_corpus_file_is_listed() -> None:
    assert sorted(EXPECTED) == sorted(p.name for p in FILES)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_every_gltf_reads_its_skin_and_animations(path: Path) -> None:
    motions = read_gltf(path)
    clips, joints = EXPECTED[path.name]
    assert sorted(m.name for m in motions) == sorted(clips)
    for m in motions:
        assert (m.num_frames - 1) / m.fps == pytest.approx(clips[m.name], abs=0.05)
        assert m.fps >= 24 and m.skeleton.num_joints == joints and m.source.format == "gltf"


def test_glb_and_gltf_with_its_buffer_agree() -> None:
    (a,) = read_gltf(GLTF_DIR / "CesiumMan.glb")
    (b,) = read_gltf(GLTF_DIR / "CesiumMan_gltf" / "CesiumMan.gltf")
    np.testing.assert_array_equal(world_positions(a), world_positions(b))


def _knee_facing_sides(path: Path) -> tuple[bool, bool]:
    """Whether the mapped left leg and hand lie on the character's left, with the facing taken from
    where the knees bend (independent of the topology fallback's toe cue)."""
    (motion,) = read_gltf(path)[:1]
    mapping, _ = detect_mapping(motion.skeleton)
    points = world_positions(motion)
    forward = np.zeros(3)
    for side in ("left", "right"):
        hip, knee, ankle = (mapping.start(f"{side}_{b}") for b in ("upper_leg", "lower_leg", "foot"))
        forward += (points[:, knee] - 0.5 * (points[:, hip] + points[:, ankle])).mean(axis=0)
    forward[1] = 0.0
    left = np.cross([0.0, 1.0, 0.0], forward / np.linalg.norm(forward))
    leg = (points[:, mapping.start("left_upper_leg")] - points[:, mapping.start("right_upper_leg")]).mean(axis=0) @ left
    hand = (points[:, mapping.start("left_hand")] - points[:, mapping.start("right_hand")]).mean(axis=0) @ left
    return bool(leg > 0), bool(hand > 0)


@pytest.mark.parametrize("name", ["CesiumMan.glb", "RiggedFigure.glb"])
def test_unnamed_humanoids_map_by_topology_with_the_right_sides(name: str) -> None:
    (motion,) = read_gltf(GLTF_DIR / name)
    mapping, _ = detect_mapping(motion.skeleton)
    assert mapping.preset == "topology"
    assert _knee_facing_sides(GLTF_DIR / name) == (True, True)


def test_non_humanoid_gltf_files_are_refused(tmp_path: Path) -> None:
    result = run_cli("run", GLTF_DIR / "Fox" / "Fox.gltf", GLTF_DIR / "RiggedSimple.glb", "-o", tmp_path / "out", "--no-cache",
                     "--set", 'pipeline.stages=["import","map","export"]')
    assert result.returncode == 1 and "Traceback" not in result.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    reasons = {f["clip"]: f["reason"] for f in summary["failures"]}
    assert "the spine" in reasons["Fox@Survey"] or "no joint has a spine going up" in reasons["Fox@Survey"]
    assert "2 joints" in reasons["RiggedSimple"]


def _gltf(tmp_path: Path, doc: dict, name: str = "bad.gltf") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_a_buffer_outside_the_files_folder_is_never_read(tmp_path: Path) -> None:
    secret = tmp_path / "secret.bin"
    secret.write_bytes(b"\0" * 64)
    inner = tmp_path / "inner"
    inner.mkdir()
    doc = json.loads((GLTF_DIR / "CesiumMan_gltf" / "CesiumMan.gltf").read_text())
    doc["buffers"] = [{"uri": "../secret.bin", "byteLength": 64}]
    with pytest.raises(InputError, match=r"buffers\[0\].uri: points outside its folder \('\.\./secret\.bin'\); refused"):
        read_gltf(_gltf(inner, doc))


def test_malformed_gltf_files_fail_with_one_line(tmp_path: Path) -> None:
    real = (GLTF_DIR / "CesiumMan.glb").read_bytes()
    doc = json.loads((GLTF_DIR / "CesiumMan_gltf" / "CesiumMan.gltf").read_text())
    short_buffer = dict(doc, buffers=[{"uri": "data:application/octet-stream;base64,AAAA", "byteLength": 3}])
    cases = {
        "truncated.glb": real[: len(real) // 2],  # the BIN chunk runs past the end
        "header_only.glb": real[:12],
        "not_json.gltf": b"{ this is not json",
        "version1.gltf": json.dumps({"asset": {"version": "1.0"}}).encode(),
        "short_buffer.gltf": json.dumps(short_buffer).encode(),  # accessors past the end of their buffer
        "no_skin.gltf": json.dumps({"asset": {"version": "2.0"}, "nodes": [{}]}).encode(),
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(InputError) as caught:
            read_gltf(path)
        assert str(caught.value).startswith(str(path)) and "\n" not in str(caught.value), name


@pytest.mark.bpy
@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_blender_agrees_with_our_gltf_reader(path: Path) -> None:
    import bpy

    motion = read_gltf(path)[0]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = int(round(motion.fps))
    bpy.ops.import_scene.gltf(filepath=str(path), bone_heuristic="TEMPERANCE")
    (armature,) = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    bones = [armature.pose.bones.get(n) or armature.pose.bones[n.replace("joint", "Node_")] for n in motion.skeleton.names]
    ours = forward_kinematics(motion)[0]
    scale = motion.source.meters_per_unit  # Blender keeps glTF's meters; mocap may have rescaled (the Fox)
    worst = 0.0
    for frame in range(motion.num_frames):
        bpy.context.scene.frame_set(frame)
        theirs = np.array([tuple(armature.matrix_world @ b.head) for b in bones])
        theirs = np.stack((theirs[:, 0], theirs[:, 2], -theirs[:, 1]), axis=1) * scale
        worst = max(worst, float(np.abs(theirs - ours[frame]).max()))
    print(f"{path.name}: largest difference {worst * 1e6:.2f} um over {motion.num_frames} frames")
    assert worst <= 1e-4


def test_an_image_outside_the_files_folder_is_never_read(tmp_path: Path) -> None:
    import shutil

    (tmp_path / "secret.png").write_bytes(b"\x89PNG not yours")
    inner = tmp_path / "inner"
    shutil.copytree(GLTF_DIR / "CesiumMan_gltf", inner)
    doc = json.loads((inner / "CesiumMan.gltf").read_text())
    doc["images"][0] = {"uri": "../secret.png"}
    (inner / "CesiumMan.gltf").write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"images\[0\].uri: points outside its folder \('\.\./secret\.png'\); refused"):
        read_gltf(inner / "CesiumMan.gltf")


@pytest.mark.parametrize("name", ["CesiumMan.glb", "CesiumMan_gltf/CesiumMan.gltf", "Fox/Fox.gltf"])
def test_the_skinned_mesh_and_its_texture_are_kept(name: str) -> None:
    (motion,) = read_gltf(GLTF_DIR / name)[:1]
    mesh = motion.mesh
    image = (GLTF_DIR / "CesiumMan_gltf" / "CesiumMan.jpg").read_bytes() if "Cesium" in name else (GLTF_DIR / "Fox" / "Texture.png").read_bytes()
    assert mesh is not None and mesh.images == (image,) and mesh.material_images == (0,)
    assert mesh.image_types == (("image/jpeg",) if "Cesium" in name else ("image/png",))
    weights = np.bincount(mesh.weight_vertex, weights=mesh.weight_value, minlength=mesh.num_vertices)
    assert weights.min() > 0.1  # every vertex bound (CesiumMan's weights sum to 0.18-1.0; skinning divides by the sum)
    assert (mesh.num_vertices, len(mesh.face_sizes)) == ((3273, 4672) if "Cesium" in name else (1728, 576))


def test_without_a_skin_the_animated_nodes_are_the_skeleton(tmp_path: Path) -> None:
    # RiggedSimple with its skin and mesh taken out: the nodes its animation moves remain.
    document, blob = _glb_parts((GLTF_DIR / "RiggedSimple.glb").read_bytes())
    skinned = read_gltf(GLTF_DIR / "RiggedSimple.glb")[0]
    document.pop("skins")
    document["nodes"] = [{k: v for k, v in n.items() if k not in ("skin", "mesh")} for n in document["nodes"]]
    (motion,) = read_gltf(_glb(tmp_path / "unskinned.glb", document, blob))
    assert motion.mesh is None and motion.num_frames == skinned.num_frames
    assert set(skinned.skeleton.names) <= set(motion.skeleton.names)  # the same unnamed nodes, joint<index>
    names = skinned.skeleton.names
    ours = world_positions(motion)[:, [motion.skeleton.index(n) for n in names]]
    assert float(np.abs(ours - world_positions(skinned)[:, : len(names)]).max()) <= 1e-9


def _glb_parts(data: bytes) -> tuple[dict, bytes]:
    import struct

    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    binary = data[20 + length + 8 :]
    return document, binary


def _glb(path: Path, document: dict, binary: bytes) -> Path:
    import struct

    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\x00" * (-len(binary) % 4)
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 28 + len(text) + len(binary)) + struct.pack("<I", len(text)) + b"JSON" + text + struct.pack("<I", len(binary)) + b"BIN\x00" + binary)
    return path
