"""The map stage: skeleton recognition, topology fallback, retargeting quality, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import StageContext
from mocap.pipeline.kinematics import world_points
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import load_rig
from mocap.pipeline.skeleton import Skeleton
from mocap.stages.map import MapConfig, MapStage, detect_mapping
from mocap.stages.map.feet import sole_height_of
from mocap.stages.map.mapping import ESSENTIAL
from mocap.stages.map.names import key

from ..conftest import BVH_DIR, BVH_FILES, REPO, run_cli

# What each corpus file is (SOURCES.md), and one joint per side that must land on the rig's left.
EXPECTED = {
    "Boxing_Toes.bvh": ("biovision", "LeftHip", "LeftShoulder"),
    "bvhtoolbox_walk01.bvh": ("lafan1", "LeftUpLeg", "LeftArm"),
    "cmu_3dsmax_131_01_walk.bvh": ("cmu_3dsmax", "LeftHip", "LeftShoulder"),
    "cmu_3dsmax_scaled_131_03_hop_meters.bvh": ("cmu_3dsmax", "LeftHip", "LeftShoulder"),
    "cmu_cgspeed_01_01_jump.bvh": ("cmu_cgspeed", "LeftUpLeg", "LeftArm"),
    "cmu_cgspeed_02_01_walk.bvh": ("cmu_cgspeed", "LeftUpLeg", "LeftArm"),
    "cmu_cgspeed_09_03_run.bvh": ("cmu_cgspeed", "LeftUpLeg", "LeftArm"),
    "mocapbank_sit_stand.bvh": ("biovision", "LeftHip", "LeftShoulder"),
}


def test_every_corpus_file_is_listed() -> None:
    assert sorted(EXPECTED) == [p.name for p in BVH_FILES]


@pytest.mark.parametrize(
    ("spellings", "expected"),
    [
        (["mixamorig:LeftUpLeg", "LeftUpLeg", "Left_UpLeg", "left-up-leg", "LEFTUPLEG"], "L:upleg"),
        (["thigh_l", "thigh.L", "L_Thigh", "Bip01 L Thigh", "DEF-thigh.L"], "L:thigh"),
        (["Character1_Spine", "Spine", "mixamorig:Spine"], "spine"),
        (["RightForeArm", "Right_ForeArm", "R_ForeArm"], "R:forearm"),
        (["lShldrBend"], "L:shldrbend"),
    ],
)
def test_names_normalise_to_one_key(spellings: list[str], expected: str) -> None:
    assert {key(s) for s in spellings} == {expected}


def test_a_side_is_a_word_not_a_letter() -> None:
    assert key("LowerBack") == "lowerback" and key("lowerback") == "lowerback" and key("Ribcage") == "ribcage"


def _map(motion: Motion, warnings: list[str] | None = None, **settings: object) -> tuple[Motion, dict]:  # type: ignore[type-arg]
    context = StageContext(clip=motion.name, input_path=Path(motion.name), warn=(warnings if warnings is not None else []).append)
    out = MapStage().run({"source": motion}, MapConfig(**settings), context)  # type: ignore[arg-type]
    return out["rig"], dict(out["mapping"].data)


def test_a_reference_pose_first_frame_is_dropped_with_a_warning(corpus: dict[str, Motion]) -> None:
    warnings: list[str] = []
    source = corpus["cmu_cgspeed_02_01_walk.bvh"]
    rig, _ = _map(source, warnings)
    assert rig.num_frames == source.num_frames - 1 and any("frame 0 is a reference pose" in w for w in warnings)
    kept, _ = _map(source, drop_reference_pose=False)
    assert kept.num_frames == source.num_frames


@pytest.fixture(scope="module")
def corpus() -> dict[str, Motion]:
    return {p.name: read_bvh(p)[0] for p in BVH_FILES}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_corpus_maps_with_the_right_preset_and_sides(corpus: dict[str, Motion], name: str) -> None:
    preset, left_leg, left_arm = EXPECTED[name]
    rig, report = _map(corpus[name])
    assert report["preset"] == preset
    assert report["mapped"]["left_upper_leg"][0] == left_leg
    assert report["mapped"]["left_upper_arm"][0] == left_arm
    assert report["mapped"]["right_upper_leg"][0] == left_leg.replace("Left", "Right")
    # SOURCES.md: the cgspeed conversions start with a reference T-pose, dropped by the map stage.
    dropped = 1 if name.startswith("cmu_cgspeed") else 0
    assert rig.skeleton.names[:3] == ("hip", "hip_to_torso", "torso") and rig.num_frames == corpus[name].num_frames - dropped


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_topology_finds_the_same_limbs_without_names(corpus: dict[str, Motion], name: str) -> None:
    source = corpus[name]
    skeleton = source.skeleton
    anonymous = Skeleton(  # names that say nothing, in the same tree
        names=tuple(f"joint{i}" for i in range(skeleton.num_joints)),
        parents=skeleton.parents,
        offsets_m=skeleton.offsets_m,
        end_site_parents=skeleton.end_site_parents,
        end_site_offsets_m=skeleton.end_site_offsets_m,
    )
    named, _ = detect_mapping(skeleton)
    by_shape, scores = detect_mapping(anonymous)
    assert by_shape.preset == "topology" and max(scores.values()) < 1.0
    for bone in ESSENTIAL:
        assert by_shape.start(bone) == named.start(bone), (bone, skeleton.names[by_shape.start(bone)])


def _angles(report: dict) -> tuple[float, float]:  # type: ignore[type-arg]
    d = report["direction_error_deg"]
    return d["mean"], d["p95"]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bone_directions_follow_the_source(corpus: dict[str, Motion], name: str) -> None:
    _, report = _map(corpus[name])
    mean, p95 = _angles(report)
    assert mean <= 3.0 and p95 <= 8.0, report["direction_error_deg"]


def test_a_pose_past_the_rig_limits_is_clamped_and_counted(corpus: dict[str, Motion]) -> None:
    # mocapbank's sit-to-stand folds the trunk onto the thighs (about 145 degrees of hip flexion,
    # Table II allows 1.9 rad): the legs are clamped, counted, and the rest still follows.
    _, report = _map(corpus["mocapbank_sit_stand.bvh"])
    assert report["clamped_frames"]["left_upper_leg"] > 100
    per_bone = report["direction_error_deg"]["per_bone"]
    assert per_bone["left_upper_arm"]["mean"] <= 3.0 and per_bone["neck"]["mean"] <= 3.0


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_planted_feet_stay_planted_and_above_the_floor(corpus: dict[str, Motion], name: str) -> None:
    _, report = _map(corpus[name])
    for side, slide in report["stance_sliding"].items():
        assert slide["rig_cm_s"] <= slide["source_cm_s"] + 2.0, (side, slide)
    assert report["lowest_foot_m"] >= -0.005


@pytest.mark.parametrize("name", sorted(n for n in EXPECTED if "walk" in n))
def test_planted_soles_are_on_the_floor(corpus: dict[str, Motion], name: str) -> None:
    # These walks' planted feet hover 2-4 mm on the median (up to 2 cm) when the rig is placed
    # from the source's pelvis alone: the simulated body then stands lower than its reference.
    _, report = _map(corpus[name])
    for side, slide in report["stance_sliding"].items():
        assert slide["sole_height_mm"]["median"] <= 1.0, (side, slide)


@pytest.mark.parametrize("name", sorted(n for n in EXPECTED if "walk" in n))
def test_a_walk_always_has_a_foot_on_the_floor(corpus: dict[str, Motion], name: str) -> None:
    # A walk has no flight. Between the frames the source's feet count as planted (a heel strike,
    # a toe-off), the body must not float: with the floor correction eased out there, the CMU
    # 02_01 walk had both soles over 2 cm up on 16 % of its frames and the 131_01 walk on 13 %.
    # Now 0 % and 6 %: in 131_01 neither source foot counts as planted for up to half a second (its
    # feet slide), and the line between the plantings around it leaves the body 2-6 cm up.
    rig_motion, _ = _map(corpus[name])
    points, rotations = world_points(rig_motion)
    names = rig_motion.skeleton.names
    rig = load_rig("paper18")
    soles = np.stack([sole_height_of(rig, side, points[:, names.index(f"{side}_foot")], rotations[:, names.index(f"{side}_foot")])
                      for side in ("left", "right")])
    floating = soles.min(axis=0) > 0.02
    assert floating.mean() <= 0.08, f"{floating.mean():.1%} of the frames have both soles over 2 cm up"


def test_rig_motion_maps_onto_itself() -> None:
    (walk,) = read_bvh(REPO / "configs" / "motions" / "walk.bvh")
    rig, report = _map(walk)
    assert report["preset"] == "rig18" and report["unmapped"] == []
    np.testing.assert_allclose(rig.root_translation_m[:, [0, 2]], walk.root_translation_m[:, [0, 2]], atol=1e-6)
    assert report["direction_error_deg"]["mean"] <= 0.5


def test_scale_source_sizes_the_rig_to_the_source(corpus: dict[str, Motion]) -> None:
    source = corpus["cmu_cgspeed_02_01_walk.bvh"]
    kept, report = _map(source)
    scaled, _ = _map(source, scale="source")
    ratio = np.linalg.norm(scaled.skeleton.offsets_m[13]) / np.linalg.norm(kept.skeleton.offsets_m[13])
    assert ratio == pytest.approx(1.0 / report["scale"], rel=1e-6)
    # The scaled rig's hips travel the source's path.
    hips = source.root_translation_m
    assert np.ptp(scaled.root_translation_m[:, 2]) == pytest.approx(np.ptp(hips[:, 2]), rel=0.05)


NON_HUMANOIDS = {
    # A 5-bone chain (like the 3ds Max box rig): no branching at all.
    "chain5": ("ROOT Bone001\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
               + "".join(f" JOINT Bone00{i}\n {{\n OFFSET 0 20 0\n CHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(2, 6))
               + " End Site\n {\n OFFSET 0 20 0\n }\n" + " }\n" * 4 + "}\n", 15),
    # A four-legged animal: legs go down, but the spine runs forward, not up.
    "quadruped": (None, 0),
}


def _quadruped_bvh() -> str:
    def chain(name: str, offset: tuple[float, float, float], links: int, step: tuple[float, float, float]) -> str:
        out = f"JOINT {name}0\n{{\nOFFSET {offset[0]} {offset[1]} {offset[2]}\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        for i in range(1, links):
            out += f"JOINT {name}{i}\n{{\nOFFSET {step[0]} {step[1]} {step[2]}\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
        out += f"End Site\n{{\nOFFSET {step[0]} {step[1]} {step[2]}\n}}\n" + "}\n" * links
        return out

    body = "ROOT Hip\n{\nOFFSET 0 60 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    body += chain("BackLegL", (10, 0, 0), 3, (0, -20, 0)) + chain("BackLegR", (-10, 0, 0), 3, (0, -20, 0)) + chain("Tail", (0, 0, -10), 3, (0, 0, -15))
    body += "JOINT Spine\n{\nOFFSET 0 0 40\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    body += chain("FrontLegL", (10, 0, 0), 3, (0, -20, 0)) + chain("FrontLegR", (-10, 0, 0), 3, (0, -20, 0)) + chain("Neck", (0, 5, 10), 2, (0, 10, 10))
    body += "}\n}\n"
    return body


@pytest.mark.parametrize("case", ["chain5", "quadruped"])
def test_non_humanoids_are_refused_with_the_reason(tmp_path: Path, case: str) -> None:
    hierarchy = NON_HUMANOIDS[case][0] or _quadruped_bvh()
    channels = hierarchy.count("CHANNELS 6") * 6 + hierarchy.count("CHANNELS 3") * 3
    path = tmp_path / f"{case}.bvh"
    path.write_text("HIERARCHY\n" + hierarchy + "MOTION\nFrames: 2\nFrame Time: 0.033333\n" + ("0 " * channels + "\n") * 2)
    result = run_cli("run", path, "-o", tmp_path / "out", "--no-cache", "--set", 'pipeline.stages=["import","map","export"]')
    assert result.returncode == 1
    assert "not a humanoid skeleton" in result.stderr + result.stdout
    assert "Traceback" not in result.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [c["status"] for c in summary["results"]] == ["failed"] and summary["failures"][0]["stage"] == "map"


def test_inspect_names_the_preset_and_saves_an_editable_mapping(tmp_path: Path) -> None:
    saved = tmp_path / "mine.toml"
    result = run_cli("inspect", BVH_DIR / "cmu_3dsmax_131_01_walk.bvh", "--json", "--save-mapping", saved)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["mapping"]["preset"] == "cmu_3dsmax"
    text = saved.read_text().replace('left_upper_leg = ["LeftHip"]', 'left_upper_leg = ["LeftKnee"]')  # an edit
    saved.write_text(text)
    source = read_bvh(BVH_DIR / "cmu_3dsmax_131_01_walk.bvh")[0]
    _, report = _map(source, mapping_file=str(saved))
    assert report["preset"] == "file:mine.toml" and report["mapped"]["left_upper_leg"] == ["LeftKnee"]


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("round_trip") / "out"
    result = run_cli(
        "run", BVH_DIR, "-o", out, "--no-cache",
        "--set", 'pipeline.stages=["import","map","export"]', "--set", "stages.export.skeleton=source",
    )
    assert result.returncode == 0, result.stderr
    return out


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_source_to_rig_to_source_keeps_the_bone_directions(round_trip: Path, name: str) -> None:
    from mocap.pipeline.kinematics import world_positions

    original = read_bvh(BVH_DIR / name)[0]
    stem = Path(name).stem
    back = read_bvh(round_trip / stem / f"{stem}.bvh")[0]
    report = json.loads((round_trip / stem / "report.json").read_text())["mapping"]
    assert back.skeleton.names == original.skeleton.names
    a = world_positions(original)[report["dropped_leading_frames"] :]
    b = world_positions(back)
    assert a.shape == b.shape
    skeleton = original.skeleton
    means = []
    for j in range(1, skeleton.num_joints):
        parent = skeleton.parents[j]
        da, db = a[:, j] - a[:, parent], b[:, j] - b[:, parent]
        if np.linalg.norm(da, axis=-1).min() < 1e-3:  # a joint on top of its parent has no direction
            continue
        cos = np.sum(da * db, axis=-1) / (np.linalg.norm(da, axis=-1) * np.linalg.norm(db, axis=-1))
        mean = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
        means.append(mean)
        # What the rig cannot represent (a foot's yaw, a pose past its limits) comes back from the
        # source, so a mapping that nothing changed comes back as it was, every bone.
        assert mean <= 0.05, (skeleton.names[parent], skeleton.names[j], mean)
    np.testing.assert_allclose(b[:, 0], a[:, 0], atol=1e-4)  # the root comes back where it was


def _renamed(skeleton: Skeleton, names: dict[str, str]) -> Skeleton:
    return Skeleton(
        names=tuple(names.get(n, f"extra{i}") for i, n in enumerate(skeleton.names)),
        parents=skeleton.parents,
        offsets_m=skeleton.offsets_m,
        end_site_parents=skeleton.end_site_parents,
        end_site_offsets_m=skeleton.end_site_offsets_m,
    )


BIOVISION_TO_MMD = {
    "Hips": "下半身", "Ab": "上半身", "Chest": "上半身2", "Neck": "首", "Head": "頭",
    **{f"{en}{part}": f"{jp}{mmd}" for en, jp in (("Left", "左"), ("Right", "右"))
       for part, mmd in (("Collar", "肩"), ("Shoulder", "腕"), ("Elbow", "ひじ"), ("Wrist", "手首"), ("Hip", "足"), ("Knee", "ひざ"), ("Ankle", "足首"), ("Toes", "つま先"))},
}


def test_japanese_bone_names_map_with_their_preset(corpus: dict[str, Motion]) -> None:
    skeleton = corpus["Boxing_Toes.bvh"].skeleton
    mapping, _ = detect_mapping(_renamed(skeleton, BIOVISION_TO_MMD))
    assert mapping.preset == "mmd"
    named, _ = detect_mapping(skeleton)
    assert all(mapping.start(b) == named.start(b) for b in ESSENTIAL)


def test_topology_takes_sides_from_the_shape_not_the_names(corpus: dict[str, Motion]) -> None:
    # Unknown names that say the opposite side: the chains on the character's left (+X, it faces
    # +Z) must still become the rig's left.
    skeleton = corpus["cmu_cgspeed_02_01_walk.bvh"].skeleton
    lying = {n: ("R_" if n.startswith("Left") else "L_" if n.startswith("Right") else "") + f"bone{i}" for i, n in enumerate(skeleton.names)}
    mapping, _ = detect_mapping(_renamed(skeleton, lying))
    assert mapping.preset == "topology"
    assert skeleton.names[mapping.start("left_upper_leg")] == "LeftUpLeg"
    assert skeleton.names[mapping.start("left_upper_arm")] == "LeftArm"
