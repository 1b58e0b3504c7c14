"""The FBX files mocap writes, as the readers studios use read them: Autodesk's FBX SDK (2019.2,
inside FBX2glTF, which converts them to GLB) and assimp (``assimp info``). Blender's and ufbx's
readings are checked in test_fbx_write.py and test_fbx_blender.py.

For each file a run writes, the GLB FBX2glTF makes of it must hold every joint as a node, moving
at every key of its animation as the BVH the same run wrote says (within 0.1 mm, in meters after
FBX2glTF's own axis and unit conversion), over the clip's whole length; the Kenney character must
come with its mesh, one skin of every bone and weights that sum to one. assimp must find the
joints as nodes and one animation with a channel per joint (and the mesh and its bones).
"""

from __future__ import annotations

import json
import re
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.converters.bvh import read_bvh
from mocap.pipeline import ReadOptions
from mocap.pipeline.kinematics import forward_kinematics

from ..conftest import DATA, REPO, run_cli

FBX2GLTF = REPO / ".venv" / "node" / "node_modules" / "fbx2gltf" / "bin" / "Linux" / "FBX2glTF"
TOLERANCE_M = 1e-4
KENNEY = DATA / "fbx" / "maya_kenney_character_7700_binary.fbx"
EXPORT = ["--set", 'stages.export.formats=["fbx","bvh"]']


def _clip_at(tmp: Path, fps: int) -> Path:
    """The authored walk with its frame time changed to ``1 / fps`` (a rate FBX has no mode for)."""
    text = (REPO / "configs" / "motions" / "walk.bvh").read_text()
    path = tmp / f"walk_{fps}fps.bvh"
    path.write_text(re.sub(r"Frame Time:\s*\S+", f"Frame Time: {1 / fps:.10f}", text))
    return path


# name -> (input, settings): the files the checks cover.
CASES = {
    "cmu_walk_rig": (DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh", ['pipeline.stages=["import","map","export"]']),
    "cmu_walk_source": (DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh", ['pipeline.stages=["import","map","export"]', "stages.export.skeleton=source"]),
    "cmu_run_rig": (DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh", ['pipeline.stages=["import","map","export"]']),
    "cmu_run_source": (DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh", ['pipeline.stages=["import","map","export"]', "stages.export.skeleton=source"]),
    "cmu_fbx_walk_source": (DATA / "fbx" / "07_01_cmu.fbx", ['pipeline.stages=["import","map","export"]', "stages.export.skeleton=source"]),
    "walk_50fps": (REPO / "configs" / "motions" / "walk.bvh", ['pipeline.stages=["import","export"]']),
    "walk_37fps": (None, ['pipeline.stages=["import","export"]']),
    "walk_z_up": (REPO / "configs" / "motions" / "walk.bvh", ['pipeline.stages=["import","export"]', "stages.export.up_axis=z"]),
    "kenney": (KENNEY, ['pipeline.stages=["import","map","export"]', "stages.export.skeleton=source"]),
}


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    """Each case's FBX and the BVH the same run wrote (in the unit its report names)."""
    root = tmp_path_factory.mktemp("fbx_readers")
    out: dict[str, tuple[Path, Path]] = {}
    for name, (source, settings) in CASES.items():
        source = source or _clip_at(root, 37)
        folder = root / name
        result = run_cli("run", source, "-o", folder, "--no-cache", *EXPORT, *(a for s in settings for a in ("--set", s)))
        assert result.returncode == 0, result.stderr
        (clip,) = [p for p in folder.iterdir() if p.is_dir()]
        out[name] = (clip / f"{clip.name}.fbx", clip / f"{clip.name}.bvh")
    return out


def _glb(path: Path) -> tuple[dict, bytes]:  # type: ignore[type-arg]
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20 : 20 + length])
    return gltf, data[28 + length :]


def _accessor(gltf: dict, blob: bytes, index: int) -> np.ndarray:  # type: ignore[type-arg]
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc["componentType"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(blob, dtype=dtype, count=acc["count"] * width, offset=start).reshape(acc["count"], width).astype(np.float64)


def _convert(fbx: Path) -> tuple[dict, bytes, str]:  # type: ignore[type-arg]
    if not FBX2GLTF.is_file():
        raise RuntimeError(f"FBX2glTF is not installed at {FBX2GLTF}; run `make test`")
    target = fbx.with_suffix("")
    done = subprocess.run([str(FBX2GLTF), "-v", "-b", "-i", str(fbx), "-o", f"{target}_sdk"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    gltf, blob = _glb(Path(f"{target}_sdk.glb"))
    return gltf, blob, done.stdout


def _world_at_keys(gltf: dict, blob: bytes) -> tuple[np.ndarray, dict[str, np.ndarray]]:  # type: ignore[type-arg]
    """The key times of the GLB's animation and every named node's world position at each."""
    (animation,) = gltf["animations"]
    times = _accessor(gltf, blob, animation["samplers"][0]["input"])[:, 0]
    nodes = gltf["nodes"]
    count = len(times)
    trs = {i: {"translation": np.tile(n.get("translation", [0, 0, 0]), (count, 1)), "rotation": np.tile(n.get("rotation", [0, 0, 0, 1]), (count, 1)),
               "scale": np.tile(n.get("scale", [1, 1, 1]), (count, 1))} for i, n in enumerate(nodes)}
    for channel in animation["channels"]:
        sampler = animation["samplers"][channel["sampler"]]
        assert np.array_equal(_accessor(gltf, blob, sampler["input"])[:, 0], times)  # one key grid
        trs[channel["target"]["node"]][channel["target"]["path"]] = _accessor(gltf, blob, sampler["output"])
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world: dict[int, np.ndarray] = {}

    def matrix(i: int) -> np.ndarray:
        if i not in world:
            m = np.tile(np.eye(4), (count, 1, 1))
            m[:, :3, :3] = Rotation.from_quat(trs[i]["rotation"]).as_matrix() * trs[i]["scale"][:, None, :]
            m[:, :3, 3] = trs[i]["translation"]
            world[i] = m if i not in parent else matrix(parent[i]) @ m
        return world[i]

    return times, {n["name"]: matrix(i)[:, :3, 3] for i, n in enumerate(nodes) if "name" in n}


def _read_bvh(bvh: Path, name: str):  # type: ignore[no-untyped-def]
    """The BVH a run wrote, read in the source's unit and axes (as the writer wrote it)."""
    units = json.loads((bvh.parent / "report.json").read_text())["motion"]["units"]
    (motion,) = read_bvh(bvh, ReadOptions(units=units, up_axis="z" if name.endswith("z_up") else "y"))
    return motion


def _bvh_at(motion, times: np.ndarray, z_up: bool) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    """World joint positions of ``motion`` at ``times``, its keys interpolated as the FBX writer's
    curves are: linearly, translations and continuous Euler XYZ angles (R = Rz Ry Rx) of the
    rotations in the file's axes (turned +90 degrees about X for a Z-up file)."""
    frame = np.clip(times / float(motion.frame_time_s), 0, motion.num_frames - 1)
    low = np.minimum(np.floor(frame + 1e-9).astype(int), motion.num_frames - 1)
    high = np.minimum(low + 1, motion.num_frames - 1)
    u = (frame - low)[:, None]
    q = np.asarray(motion.local_rotations_quat_wxyz)
    basis = Rotation.from_euler("x", 90 if z_up else 0, degrees=True)
    in_file = basis * Rotation.from_quat(q[..., [1, 2, 3, 0]].reshape(-1, 4)) * basis.inv()
    euler = np.unwrap(in_file.as_euler("xyz").reshape(q.shape[0], q.shape[1], 3), axis=0)
    angles = euler[low] * (1 - u[:, :, None]) + euler[high] * u[:, :, None]
    back = basis.inv() * Rotation.from_euler("xyz", angles.reshape(-1, 3)) * basis
    rotations = back.as_quat().reshape(len(times), -1, 4)[..., [3, 0, 1, 2]]
    translations = motion.joint_translations_m()
    local_t = translations[low] * (1 - u[:, :, None]) + translations[high] * u[:, :, None]
    sampled = motion.replace(root_translation_m=local_t[:, 0], local_rotations_quat_wxyz=rotations, local_translations_m=local_t)
    positions = forward_kinematics(sampled)[0]
    return {name: positions[:, j] for j, name in enumerate(motion.skeleton.names)}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_fbx_sdk_reads_every_joint_moving_as_the_bvh_of_the_same_run(name: str, written: dict[str, tuple[Path, Path]]) -> None:
    fbx, bvh = written[name]
    gltf, blob, log = _convert(fbx)
    motion = _read_bvh(bvh, name)
    times, theirs = _world_at_keys(gltf, blob)
    assert set(motion.skeleton.names) <= set(theirs), sorted(set(motion.skeleton.names) - set(theirs))
    assert times[0] == 0.0 and times[-1] >= motion.duration_s - 1 / 24 - 1e-6  # the whole clip, on FBX2glTF's 24 fps grid
    ours = _bvh_at(motion, times, name.endswith('z_up'))
    error = max(float(np.abs(theirs[n] - ours[n]).max()) for n in motion.skeleton.names)
    assert error <= TOLERANCE_M, f"{name}: {error * 1000:.3f} mm"


def test_the_fbx_sdk_reads_the_kenney_mesh_and_its_skin(written: dict[str, tuple[Path, Path]]) -> None:
    fbx, _ = written["kenney"]
    gltf, blob, _ = _convert(fbx)
    original, _, _ = _convert_original()
    (mesh,) = gltf["meshes"]
    (primitive,) = mesh["primitives"]
    (skin,) = gltf["skins"]
    vertices = gltf["accessors"][primitive["attributes"]["POSITION"]]["count"]
    assert vertices == original["accessors"][original["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"]
    positions = _accessor(gltf, blob, primitive["attributes"]["POSITION"])
    assert len(np.unique(np.round(positions, 5), axis=0)) == 804  # the character's own vertices, split where corners differ
    from mocap.converters.fbx import read_fbx

    (motion,) = read_fbx(KENNEY)
    assert sorted(gltf["nodes"][j]["name"] for j in skin["joints"]) == sorted(motion.mesh.skin_joints)  # every bone
    weights = _accessor(gltf, blob, primitive["attributes"]["WEIGHTS_0"])
    assert np.allclose(weights.sum(axis=1), 1.0, atol=1e-3)
    assert [m["name"] for m in gltf["materials"]] == list(motion.mesh.materials)  # ("skin",)


_ORIGINAL: list[tuple[dict, bytes, str]] = []  # type: ignore[type-arg]


def _convert_original() -> tuple[dict, bytes, str]:  # type: ignore[type-arg]
    if not _ORIGINAL:
        import shutil
        import tempfile

        folder = Path(tempfile.mkdtemp(prefix="kenney-sdk-"))
        copy = folder / KENNEY.name
        shutil.copyfile(KENNEY, copy)
        _ORIGINAL.append(_convert(copy))
    return _ORIGINAL[0]


def _assimp(path: Path) -> str:
    done = subprocess.run(["assimp", "info", str(path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return done.stdout


def _count(report: str, label: str) -> int:
    match = re.search(rf"^{label}:\s+(\d+)", report, re.MULTILINE)
    assert match, f"no {label!r} in assimp's report"
    return int(match.group(1))


@pytest.mark.parametrize("name", sorted(CASES))
def test_assimp_reads_the_joints_and_one_animation_with_a_channel_per_joint(name: str, written: dict[str, tuple[Path, Path]]) -> None:
    fbx, bvh = written[name]
    report = _assimp(fbx)
    (motion,) = read_bvh(bvh)
    hierarchy = report.split("Node hierarchy:", 1)[1]
    assert all(re.search(rf"\b{re.escape(joint)}\b", hierarchy) for joint in motion.skeleton.names)
    assert _count(report, "Animations") == 1
    assert _count(report, "Animation Channels") == motion.skeleton.num_joints
    if name == "kenney":
        from mocap.converters.fbx import read_fbx

        (source,) = read_fbx(KENNEY)
        assert _count(report, "Meshes") == 1 and _count(report, "Bones") == len(source.mesh.skin_joints)
