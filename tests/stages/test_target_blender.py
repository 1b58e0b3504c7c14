"""Blender as the oracle of ``skeleton = "target"``: the simulated CMU 02_01 walk put on four
characters of the corpus (used as bind-pose characters, their own animation ignored), written as
FBX, GLB and USD, opened with Blender's own importers. Each opens with its mesh bound by an
armature modifier (the HumanIK file has none: its GLB and USD get a capsule body, as the rig
does) and its animation; its bone directions agree with the rig motion's (the rig BVH of the same
run, opened in Blender too); its stance ankles move no faster than the rig's plus 1 cm/s; its
skin (or, without one, its feet) never goes more than 1 cm below the floor. The Khronos validator
and USD's validation pass the GLB and the USD."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocap.pipeline.contact import horizontal_speed, planted
from mocap.pipeline.kinematics import forward_kinematics
from mocap.stages.map import load_character

from ..conftest import CMU_WALK, run_cli
from .test_target import CESIUM, FIGURE, HUMANIK, KENNEY

pytestmark = pytest.mark.bpy

FORMATS = ("fbx", "glb", "usd")
# rig bone -> the rig bone whose joint ends it: the segments compared (the neck's head is a tip,
# placed differently by each format's importer).
SEGMENTS = {
    "hip": "neck",
    "left_upper_arm": "left_lower_arm",
    "left_lower_arm": "left_hand",
    "right_upper_arm": "right_lower_arm",
    "right_lower_arm": "right_hand",
    "left_upper_leg": "left_lower_leg",
    "left_lower_leg": "left_foot",
    "right_upper_leg": "right_lower_leg",
    "right_lower_leg": "right_foot",
}
DIRECTION_MEAN_DEG = 3.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The walk simulated once (a shared cache), written on the rig as BVH and on each character."""
    root = tmp_path_factory.mktemp("target_blender")
    cache = root / "cache"
    out = {}
    done = run_cli("run", CMU_WALK, "-o", root / "rig", "--cache-dir", cache, "--set", 'stages.export.formats=["bvh"]', "--set", 'stages.export.units="m"')
    assert done.returncode == 0, done.stderr
    out["rig"] = root / "rig" / CMU_WALK.stem / f"{CMU_WALK.stem}.bvh"
    for target in (KENNEY, CESIUM, FIGURE, HUMANIK):
        folder = root / target.stem
        done = run_cli("run", CMU_WALK, "-o", folder, "--target", target, "--cache-dir", cache, "--set", f"stages.export.formats={json.dumps(list(FORMATS))}")
        assert done.returncode == 0, done.stderr
        (result,) = json.loads((folder / "summary.json").read_text())["results"]
        assert "track" in result["cached_stages"]  # the same simulated motion as the rig's
        out[target.stem] = folder / CMU_WALK.stem
    return out


def _open(path: Path):  # type: ignore[no-untyped-def]
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.suffix == ".fbx":
        bpy.ops.import_scene.fbx(filepath=str(path), ignore_leaf_bones=False, automatic_bone_orientation=False, anim_offset=0.0)
    elif path.suffix == ".glb":
        bpy.ops.import_scene.gltf(filepath=str(path))
    elif path.suffix == ".bvh":
        bpy.ops.import_anim.bvh(filepath=str(path), target="ARMATURE", global_scale=1.0, frame_start=1, use_fps_scale=False, rotate_mode="NATIVE")
    else:
        bpy.ops.wm.usd_import(filepath=str(path))
    armature = max((o for o in bpy.context.scene.objects if o.type == "ARMATURE"), key=lambda a: len(a.pose.bones))
    return bpy, armature


def _sample(path: Path, bones: list[str], frames: int, *, skin_every: int = 0) -> dict[str, object]:
    """Blender's world head positions ``(F, B, 3)`` of ``bones`` at each of the clip's ``frames``
    (its keys spread over the action's frame range, whatever the file's frame rate); the lowest
    point of the bound meshes every ``skin_every`` frames; and what it found in the file."""
    bpy, armature = _open(path)
    action = armature.animation_data.action if armature.animation_data else None
    assert action is not None, f"{path.name}: Blender finds no animation"
    start, end = action.frame_range
    bound = [o for o in bpy.context.scene.objects if o.type == "MESH" and any(m.type == "ARMATURE" and m.object == armature for m in o.modifiers)]
    heads = np.empty((frames, len(bones), 3))
    lowest = []
    for f in range(frames):
        at = start + f * (end - start) / (frames - 1)
        bpy.context.scene.frame_set(int(np.floor(at)), subframe=float(at - np.floor(at)))
        for b, name in enumerate(bones):
            heads[f, b] = armature.matrix_world @ armature.pose.bones[name].head
        if skin_every and bound and f % skin_every == 0:
            depsgraph = bpy.context.evaluated_depsgraph_get()
            low = np.inf
            for obj in bound:
                evaluated = obj.evaluated_get(depsgraph)
                mesh = evaluated.to_mesh()
                co = np.array([tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices])
                evaluated.to_mesh_clear()
                low = min(low, float(co[:, 2].min()))
            lowest.append(low)
    return {"heads": heads, "bound_meshes": len(bound), "lowest": np.array(lowest), "span": end - start, "fps": bpy.context.scene.render.fps}


def _directions(heads: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    d = np.stack([heads[:, b] - heads[:, a] for a, b in pairs], axis=1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def rig_sampled(runs: dict[str, Path]) -> dict[str, object]:
    bones = sorted({*SEGMENTS, *SEGMENTS.values()})
    rig = load_character(KENNEY).rig  # the rig's bone names
    assert set(bones) <= {b.name for b in rig.bones}
    frames = int(next(line for line in runs["rig"].read_text().splitlines() if line.startswith("Frames:")).split()[1])
    return {"bones": bones, "frames": frames, **_sample(runs["rig"], bones, frames)}


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("target", [KENNEY, CESIUM, FIGURE, HUMANIK], ids=lambda p: p.stem)
def test_blender_opens_the_character_with_the_rigs_motion(target: Path, fmt: str, runs: dict[str, Path], rig_sampled: dict[str, object]) -> None:
    character = load_character(target)
    names = character.bind.skeleton.names
    start = {bone: names[character.mapping.chains[bone][0]] for bone in {*SEGMENTS, *SEGMENTS.values()}}
    ankles = [start["left_foot"], start["right_foot"]]
    bones = sorted({*start.values()})
    frames = int(rig_sampled["frames"])  # type: ignore[call-overload]
    path = runs[target.stem] / f"{CMU_WALK.stem}.{fmt}"
    has_body = character.bind.mesh is not None or fmt != "fbx"  # a capsule body where there is no mesh (GLB, USD)
    found = _sample(path, bones, frames, skin_every=8 if has_body else 0)
    assert found["bound_meshes"] == (1 if has_body else 0), f"{path.name}: expected {'one mesh' if has_body else 'no mesh'} bound to the armature"
    if fmt == "usd":  # Blender keys a USD stage's time codes one per frame (the stage says 120 per second)
        assert found["span"] == pytest.approx(frames - 1, abs=0.5)
    else:  # the importer places the keys in seconds at the scene's frame rate
        assert float(found["span"]) / float(found["fps"]) == pytest.approx((frames - 1) / 120.0, abs=0.01)  # type: ignore[arg-type]
    heads = found["heads"]
    rig_bones: list[str] = rig_sampled["bones"]  # type: ignore[assignment]
    ours = _directions(heads, [(bones.index(start[a]), bones.index(start[b])) for a, b in SEGMENTS.items()])  # type: ignore[arg-type]
    theirs = _directions(rig_sampled["heads"], [(rig_bones.index(a), rig_bones.index(b)) for a, b in SEGMENTS.items()])  # type: ignore[arg-type]
    angles = np.degrees(np.arccos(np.clip(np.einsum("fbi,fbi->fb", ours, theirs), -1.0, 1.0)))
    assert angles.mean() <= DIRECTION_MEAN_DEG, {bone: round(float(a), 2) for bone, a in zip(SEGMENTS, angles.mean(axis=0))}
    dt = 1.0 / 120.0
    rig_heads: np.ndarray = rig_sampled["heads"]  # type: ignore[assignment]
    for side, ankle in enumerate(ankles):
        rig_ankle = rig_heads[:, rig_bones.index(("left_foot", "right_foot")[side])]
        down = planted(rig_ankle, dt, up_axis=2)
        assert down.sum() > 0.1 * frames  # stance frames to measure on (the shared definition is strict)
        ankle_path = heads[:, bones.index(ankle)]  # type: ignore[index]
        speed = horizontal_speed(ankle_path, dt, up_axis=2)[down].mean()
        assert speed <= horizontal_speed(rig_ankle, dt, up_axis=2)[down].mean() + 0.01
        if not has_body:  # no skin to stand on: the stance ankle never sinks below its standing height (the bind pose's)
            standing = float(forward_kinematics(character.bind)[0][0, character.leg(("left", "right")[side])[2], 1]) - character.floor
            assert ankle_path[down, 2].min() >= standing - 0.01
    if has_body:
        assert float(np.min(found["lowest"])) >= -0.01  # type: ignore[call-overload]


@pytest.mark.parametrize("target", [KENNEY, CESIUM, FIGURE, HUMANIK], ids=lambda p: p.stem)
def test_the_khronos_validator_and_usd_validation_pass_the_character(target: Path, runs: dict[str, Path]) -> None:
    from pxr import Usd

    from ..converters.test_gltf_write import validate
    from ..converters.test_usd_write import validation_errors

    report = validate(runs[target.stem] / f"{CMU_WALK.stem}.glb")
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    stage = Usd.Stage.Open(str(runs[target.stem] / f"{CMU_WALK.stem}.usd"))
    assert validation_errors(stage) == []
    assert stage.GetPrimAtPath("/Character/Body")  # the character's own mesh, or the capsule body
