"""The USD writer, checked with ``pxr`` itself: UsdSkel's own joint and skinning computations, the
stage metadata, and USD's validation framework (what ``usdchecker`` runs)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation

from mocap.converters.fbx import read_fbx
from mocap.converters.usd import write_usd
from mocap.pipeline import ReadOptions, Skeleton, StageContext, WriteOptions
from mocap.pipeline.kinematics import forward_kinematics, skinned_vertices
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

from ..conftest import DATA, REPO, run_cli

TOLERANCE_M = 1e-4
SOURCES = sorted([*DATA.glob("bvh/*.bvh"), *DATA.glob("fbx/*.fbx"), *DATA.glob("gltf/*.glb"), REPO / "configs" / "motions" / "walk.bvh"])
KENNEY = DATA / "fbx" / "maya_kenney_character_7700_binary.fbx"


def first_clip(path: Path):  # type: ignore[no-untyped-def]
    return reader_for(path)(path, ReadOptions(), lambda _: None)[0]


def to_mocap(points: np.ndarray, stage: Usd.Stage) -> np.ndarray:
    """Stage coordinates ``(..., 3)`` in meters, +Y up."""
    out = points * UsdGeom.GetStageMetersPerUnit(stage)
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        out = np.stack((out[..., 0], out[..., 2], -out[..., 1]), axis=-1)
    return out


def usdskel_joints(stage: Usd.Stage, frames: int) -> np.ndarray:
    """World joint positions ``(F, J, 3)`` as UsdSkel computes them."""
    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Skeleton")))
    out = [[list(m.ExtractTranslation()) for m in query.ComputeJointWorldTransforms(UsdGeom.XformCache(f))] for f in range(frames)]
    return to_mocap(np.array(out), stage)


def validation_errors(stage: Usd.Stage) -> list[str]:
    context = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName()}: {e.GetMessage()}" for e in context.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_usdskel_computes_our_joints_on_every_frame(path: Path, tmp_path: Path) -> None:
    motion = first_clip(path)
    stage = Usd.Stage.Open(str(write_usd(motion, tmp_path / "out.usda")[0]))
    assert validation_errors(stage) == []
    assert stage.GetTimeCodesPerSecond() == pytest.approx(round(motion.fps) if abs(motion.fps - round(motion.fps)) < 1e-4 * motion.fps else motion.fps)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, motion.num_frames - 1)
    assert stage.GetDefaultPrim().GetPath() == "/Character"
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/Character/Skeleton"))
    joints = list(skeleton.GetJointsAttr().Get())
    assert all(j.count("/") == 0 or joints.index(j.rsplit("/", 1)[0]) < i for i, j in enumerate(joints))  # parents first
    assert list(skeleton.GetPrim().GetCustomDataByKey("mocap:jointNames")) == list(motion.skeleton.names)
    worst = float(np.abs(usdskel_joints(stage, motion.num_frames) - forward_kinematics(motion)[0]).max())
    assert worst <= TOLERANCE_M, worst


@pytest.mark.parametrize(("suffix", "up_axis", "units"), [(".usdc", "z", "cm"), (".usd", "y", "m"), (".usda", "z", "inch")])
def test_crate_text_axes_and_units_are_declared(suffix: str, up_axis: str, units: str, tmp_path: Path) -> None:
    motion = first_clip(DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh")
    out = write_usd(motion, tmp_path / f"out{suffix}", WriteOptions(up_axis=up_axis, units=units))[0]  # type: ignore[arg-type]
    assert (out.read_bytes()[:8] == b"PXR-USDC") == (suffix != ".usda")
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == (UsdGeom.Tokens.z if up_axis == "z" else UsdGeom.Tokens.y)
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx({"m": 1.0, "cm": 0.01, "inch": 0.0254}[units])
    assert validation_errors(stage) == []
    assert float(np.abs(usdskel_joints(stage, motion.num_frames) - forward_kinematics(motion)[0]).max()) <= TOLERANCE_M


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_usdskel_skins_the_kenney_character_as_we_do(up_axis: str, tmp_path: Path) -> None:
    (motion,) = read_fbx(KENNEY)
    stage = Usd.Stage.Open(str(write_usd(motion, tmp_path / "kenney.usdc", WriteOptions(up_axis=up_axis))[0]))  # type: ignore[arg-type]
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(binding.GetSkeleton())
    (target,) = binding.GetSkinningTargets()
    ours = skinned_vertices(motion)
    worst = 0.0
    for f in range(motion.num_frames):
        points = UsdGeom.Mesh(target.GetPrim()).GetPointsAttr().Get(f)
        assert target.ComputeSkinnedPoints(query.ComputeSkinningTransforms(f), points, f)
        worst = max(worst, float(np.abs(to_mocap(np.array(points), stage) - ours[f]).max()))
    assert float(np.ptp(ours, axis=0).max()) > 0.5 and worst <= TOLERANCE_M, worst


def test_the_rig_gets_a_capsule_body_and_odd_names_become_valid_paths(tmp_path: Path) -> None:
    path = DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh"
    rig = MapStage().run({"source": first_clip(path)}, MapConfig(), StageContext(clip=path.stem, input_path=path, warn=lambda _: None))["rig"]
    stage = Usd.Stage.Open(str(write_usd(rig, tmp_path / "rig.usda")[0]))
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/Character/Body"))
    assert len(body.GetPointsAttr().Get()) > 500 and validation_errors(stage) == []
    # Joint names that are not USD identifiers (spaces, dots, a digit first, non-ASCII) are made so.
    skel = rig.skeleton
    odd = Skeleton(names=("1 hip", *(f"j.{n}" if i % 2 else f"骨{i}" for i, n in enumerate(skel.names[1:], 1))), parents=skel.parents, offsets_m=skel.offsets_m, rest_rotations_quat_wxyz=skel.rest_rotations_quat_wxyz)
    renamed = rig.replace(skeleton=odd)
    stage = Usd.Stage.Open(str(write_usd(renamed, tmp_path / "odd.usda")[0]))
    assert validation_errors(stage) == []
    assert float(np.abs(usdskel_joints(stage, renamed.num_frames) - forward_kinematics(renamed)[0]).max()) <= TOLERANCE_M


def test_the_pipeline_writes_usd_next_to_the_other_formats(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_cli("run", REPO / "configs" / "motions" / "walk.bvh", "-o", out, "--no-cache", "--set", 'stages.export.formats=["usda","usdc","bvh"]')
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["results"][0]["outputs"]) == ["walk/walk.bvh", "walk/walk.usda", "walk/walk.usdc"]
    assert validation_errors(Usd.Stage.Open(str(out / "walk" / "walk.usdc"))) == []
