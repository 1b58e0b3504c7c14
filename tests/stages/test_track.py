"""The track stage: the MuJoCo character, its reference, level-1 tracking and level-2 pulls."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import ConfigError, ReadOptions, StageContext, world_positions
from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import StageError
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.rig import load_rig
from mocap.pipeline.schema import build_config
from mocap.stages.track import TrackConfig, TrackStage
from mocap.stages.track.body import TO_MUJOCO, build_character
from mocap.stages.track.output import body_positions, reference_qpos
from mocap.stages.track.reference import build_reference

from ..conftest import REPO, run_cli

WALK = REPO / "configs" / "motions" / "walk.bvh"
DOFS = {"ball": 3, "universal": 2, "hinge": 1}


@pytest.fixture(scope="module")
def walk():  # type: ignore[no-untyped-def]
    return read_bvh(WALK)[0]


def run_track(motion, **settings):  # type: ignore[no-untyped-def]
    config = build_config(TrackConfig, settings, "stages.track")
    warnings: list[str] = []
    out = TrackStage().run({"source": motion}, config, StageContext(clip="walk", input_path=WALK, warn=warnings.append))
    return out["simulated"], dict(out["tracking"].data), warnings


def test_character_is_the_rig() -> None:
    rig = load_rig()
    character = build_character(rig, timestep_s=0.005)
    model = character.model
    for bone in rig.bones:
        body = model.body(bone.name)
        assert model.body_mass[body.id] == pytest.approx(bone.mass_kg)
        hinges = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body.id and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        assert len(hinges) == (0 if bone.joint == "free" else DOFS[bone.joint]), bone.name
        for j, dof in zip(hinges, bone.dofs):
            assert tuple(model.jnt_range[j]) == (dof.lower, dof.upper)
            np.testing.assert_allclose(model.jnt_axis[j], TO_MUJOCO @ np.array(dof.axis))
    assert character.total_mass_kg == pytest.approx(70.9)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE
    # Standing in the rest pose: feet on the ground, nothing else touching anything.
    data = mujoco.MjData(model)
    data.qpos[:3] = TO_MUJOCO @ np.array(rig.bones[0].offset_m)
    data.qpos[3] = 1.0
    mujoco.mj_forward(model, data)
    touching = {model.body(int(model.geom_bodyid[g])).name for c in range(data.ncon) for g in (data.contact.geom1[c], data.contact.geom2[c]) if g != 0}
    assert touching <= {"left_foot", "right_foot"}


# de Leva (1996), segment masses of men in percent of body mass, as the anthro18 preset splits
# them over the rig's bones (the upper trunk's 15.96 % between the torso and the two shoulders).
DE_LEVA_PERCENT = {
    "hip": 11.17, "hip_to_torso": 16.33, "torso": 12.96, "shoulder": 1.50, "neck": 6.94, "upper_arm": 2.71,
    "lower_arm": 1.62, "hand": 0.61, "upper_leg": 14.16, "lower_leg": 4.33, "foot": 1.37,
}


def test_anthropometric_preset_is_the_paper_rig_with_de_leva_masses(walk) -> None:  # type: ignore[no-untyped-def]
    paper, anthro = load_rig("paper18"), load_rig("anthro18")
    assert sum(b.mass_kg for b in anthro.bones) == pytest.approx(70.9, abs=1e-6)
    for a, p in zip(anthro.bones, paper.bones):
        part = a.name.removeprefix("left_").removeprefix("right_")
        assert a.mass_kg == pytest.approx(70.9 * DE_LEVA_PERCENT[part] / 100.0, abs=0.015), a.name  # rounded to 10 g
        assert (a.name, a.parent, a.offset_m, a.joint, a.dofs, a.shape, a.control) == (p.name, p.parent, p.offset_m, p.joint, p.dofs, p.shape, p.control)
    model = build_character(anthro, timestep_s=0.005).model
    assert model.body_mass[model.body("left_hand").id] == pytest.approx(0.43)
    _, report, _ = run_track(walk, rig="anthro18")
    assert report["fall"] is None and [level["level"] for level in report["levels"]] == [1]
    assert report["mpjpe_m"]["lower_body"] <= 0.05 and report["mpjpe_m"]["upper_body"] <= 0.01
    assert report["foot_skate_cm_s"] <= 2.0 and report["max_penetration_m"] <= 0.005
    push = {"time": 2.0, "body": "torso", "force": [0.0, 0.0, 600.0], "duration": 0.2}
    _, report, _ = run_track(walk, rig="anthro18", perturbations=[push])
    assert report["fall"]["direction"] == "front"


def test_bad_rig_names_the_bone(tmp_path: Path) -> None:
    text = (REPO / "configs" / "rig" / "paper18.toml").read_text()
    start = text.index("[bones.left_hand]")
    end = text.index("[bones.right_shoulder]")
    block = "\n".join(line for line in text[start:end].splitlines() if not line.startswith("control"))
    broken = tmp_path / "broken.toml"
    broken.write_text(text[:start] + block + "\n\n" + text[end:])
    with pytest.raises(ConfigError, match=r"bones.left_hand.control: every jointed bone needs servo settings"):
        build_character(load_rig(broken), timestep_s=0.005)


def test_reference_states_reproduce_the_motion(walk) -> None:  # type: ignore[no-untyped-def]
    character = build_character(load_rig(), timestep_s=0.005)
    reference = build_reference(walk, character, control_rate_hz=50.0)  # one tick per frame
    positions = body_positions(character, reference_qpos(character, reference))
    expected, _ = forward_kinematics(walk)
    assert positions.shape[0] == walk.num_frames
    np.testing.assert_allclose(positions, expected @ TO_MUJOCO.T, atol=1e-9)


def test_walk_tracks_without_falling_and_repeats_exactly(walk) -> None:  # type: ignore[no-untyped-def]
    simulated, report, warnings = run_track(walk)
    assert report["fall"] is None
    assert [level["level"] for level in report["levels"]] == [1]
    assert report["mpjpe_m"]["lower_body"] <= 0.05
    assert report["mpjpe_m"]["upper_body"] <= 0.01
    assert report["foot_skate_cm_s"] <= 2.0 and report["foot_skate_ticks"] > 600  # over most of the stance ticks
    assert report["max_penetration_m"] <= 0.005
    assert report["hip_height_ratio_min"] >= 0.7
    assert report["first_ground_contact"] == {}  # only the feet touch the ground
    assert 0 < report["root_assist"]["mean_fraction_of_weight"] < 1
    assert simulated.skeleton.names == walk.skeleton.names and simulated.num_frames == walk.num_frames
    # The simulated body walks the reference's path.
    travelled = world_positions(simulated)[-1, 0, 2] - world_positions(simulated)[0, 0, 2]
    assert travelled == pytest.approx(walk.root_translation_m[-1, 2] - walk.root_translation_m[0, 2], abs=0.1)
    again, second, _ = run_track(walk)
    np.testing.assert_array_equal(again.local_rotations_quat_wxyz, simulated.local_rotations_quat_wxyz)
    np.testing.assert_array_equal(again.root_translation_m, simulated.root_translation_m)
    assert {k: v for k, v in second.items() if k != "realtime_factor"} == {k: v for k, v in report.items() if k != "realtime_factor"}


@pytest.mark.parametrize("rig", ["paper18", "anthro18"])
def test_light_arm_pull_is_level_two_and_the_arm_returns(walk, rig: str) -> None:  # type: ignore[no-untyped-def]
    pull = {"time": 2.0, "body": "right_lower_arm", "force": [-50.0, 0.0, 0.0], "duration": 0.2}
    simulated, report, _ = run_track(walk, perturbations=[pull], rig=rig)
    assert report["fall"] is None
    levels = report["levels"]
    assert levels[1] == {"t": 2.0, "level": 2, "segment": "right_arm", "torso": False}
    back = next(level["t"] for level in levels[2:] if level["level"] == 1)
    assert back <= 2.2 + 1.0
    # One second after the pull ends the hand is within 5 cm of where the reference has it.
    frame = int(round(3.2 * walk.fps))
    hand = walk.skeleton.index("right_hand")
    ours, _ = forward_kinematics(simulated)
    ref, _ = forward_kinematics(walk)
    assert np.linalg.norm((ours[frame, hand] - ours[frame, 0]) - (ref[frame, hand] - ref[frame, 0])) < 0.05
    # The pull moved the arm while it lasted: the test is not vacuous.
    during = int(round(2.2 * walk.fps))
    moved = np.linalg.norm((ours[during, hand] - ours[during, 0]) - (ref[during, hand] - ref[during, 0]))
    assert moved > 0.01


@pytest.mark.parametrize(
    "settings,message",
    [
        ({"perturbations": [{"body": "tail"}]}, "invalid body 'tail'. Valid bodies: ['hip'"),
        ({"timestep": 0.01}, "stages.track.timestep: expected a step in (0, 0.005]"),
        ({"root_assist": -1.0}, "stages.track.root_assist"),
        ({"gains": 2}, "stages.track: unknown key 'gains'"),
    ],
)
def test_config_errors(settings: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_config(TrackConfig, settings, "stages.track")
    assert message in str(info.value)


def test_track_refuses_a_motion_not_on_the_rig() -> None:
    (cmu,) = read_bvh(REPO.parent / "shared" / "data" / "bvh" / "cmu_cgspeed_09_03_run.bvh")
    with pytest.raises(Exception, match="expected a motion on the 18-bone rig"):
        run_track(cmu)


def test_pipeline_reports_tracking(tmp_path: Path) -> None:
    result = run_cli("run", WALK, "-o", tmp_path / "out", "--no-cache", "--set", 'pipeline.stages=["import","track","export"]')
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "out" / "walk" / "report.json").read_text())
    tracking = report["tracking"]
    for key in ("engine", "mujoco_version", "timestep", "control_rate", "realtime_factor", "levels", "fall", "first_ground_contact",
                "head_impact_speed", "mpjpe_m", "foot_skate_cm_s", "max_penetration_m", "root_assist", "reference_balance"):
        assert key in tracking, key
    # The authored walk stands throughout, and it is not balanced on the rig's soles (it keeps its
    # centre of mass on the midline): what following it exactly would take is reported.
    balance = tracking["reference_balance"]
    assert balance["standing_fraction_of_ticks"] == 1.0
    assert 0.3 < balance["zmp_outside_fraction_of_standing"] < 1.0 and 0.0 < balance["zmp_outside_median_m"] < balance["zmp_outside_p90_m"]
    assert 0.0 < balance["implied_force_mean_fraction_of_weight"] < balance["implied_force_p90_fraction_of_weight"]
    assert tracking["engine"] == "mujoco" and tracking["mujoco_version"] == mujoco.__version__
    assist = tracking["root_assist"]
    assert set(assist) == {"impulse_Ns", "mean_fraction_of_weight", "peak_fraction_of_weight", "vertical_mean_fraction_of_weight",
                           "horizontal_mean_fraction_of_weight", "acting_fraction_of_ticks", "torque_mean_nm", "torque_peak_nm"}
    assert 0.0 < assist["torque_mean_nm"] <= assist["torque_peak_nm"] <= 500.0  # the orientation torque's cap
    # The parts and the peak are consistent with the mean, and the mean with the impulse over the clip.
    assert 0.0 < assist["mean_fraction_of_weight"] <= assist["peak_fraction_of_weight"]
    assert abs(assist["vertical_mean_fraction_of_weight"]) <= assist["mean_fraction_of_weight"] + 1e-4
    assert assist["horizontal_mean_fraction_of_weight"] <= assist["mean_fraction_of_weight"] + 1e-4
    assert 0.0 < assist["acting_fraction_of_ticks"] <= 1.0
    duration = report["motion"]["duration_s"]
    assert assist["impulse_Ns"] == pytest.approx(assist["mean_fraction_of_weight"] * tracking["body_weight_n"] * duration, rel=0.02)
    assert tracking["body_weight_n"] == pytest.approx(70.9 * 9.81, rel=1e-4)
    (exported,) = read_bvh(tmp_path / "out" / "walk" / "walk.bvh")
    assert exported.num_frames == 401


@pytest.mark.parametrize("rig", ["paper18", "anthro18"])
def test_moderate_pull_brings_in_the_torso(walk, rig: str) -> None:  # type: ignore[no-untyped-def]
    pull = {"time": 2.0, "body": "right_lower_arm", "force": [-200.0, 0.0, 0.0], "duration": 0.2}
    _, report, _ = run_track(walk, perturbations=[pull], rig=rig)
    assert report["fall"] is None
    assert any(level["segment"] == "right_arm" and level["torso"] for level in report["levels"])
    assert report["levels"][-1]["level"] == 1


PUSHES = {"front": [0.0, 0.0, 600.0], "back": [0.0, 0.0, -600.0], "left": [600.0, 0.0, 0.0], "right": [-600.0, 0.0, 0.0]}


@pytest.mark.parametrize("direction", list(PUSHES))
def test_strong_push_falls_the_way_it_was_pushed(walk, direction: str) -> None:  # type: ignore[no-untyped-def]
    push = {"time": 2.0, "body": "torso", "force": PUSHES[direction], "duration": 0.2}
    simulated, report, _ = run_track(walk, perturbations=[push])
    assert report["fall"]["direction"] == direction and report["fall"]["reference"] == f"fall_{direction}"
    assert report["levels"][-1]["level"] == 3 and 2.0 <= report["fall"]["t"] <= 2.6
    pos, _ = forward_kinematics(simulated)
    assert pos[-1, 0, 1] < 0.4  # the motion ends on the ground
    push_frame = int(round(2.0 * walk.fps))
    sideways, forward = pos[-1, 0, 0] - pos[push_frame, 0, 0], pos[-1, 0, 2] - pos[push_frame, 0, 2]
    expected = {"front": (forward, 1), "back": (forward, -1), "left": (sideways, 1), "right": (sideways, -1)}
    moved, sign = expected[direction]
    assert sign * moved > 0.3  # displaced the way it fell (the walk heads +Z, its left is +X)
    contacts = report["first_ground_contact"]
    if direction != "back":  # bracing: a hand or lower arm reaches the ground before the head
        arms = [t for bone, t in contacts.items() if bone.endswith(("hand", "lower_arm"))]
        assert arms and min(arms) < contacts.get("neck", float("inf"))


@pytest.mark.parametrize("direction", list(PUSHES))
def test_strong_pushes_through_the_gait_fall_the_way_they_were_pushed(walk, direction: str) -> None:  # type: ignore[no-untyped-def]
    # The same push at seven moments of the gait: a push that only stops the walk must not let
    # the legs carry the body on into the other direction. From the front, the push (about
    # 1.7 m/s on the body) barely outweighs the walk's own 1.1 m/s: the body sits down 0.2 to
    # 0.5 m behind where it was pushed, so 0.2 m is the pushed way.
    axis, sign = {"front": (2, 1), "back": (2, -1), "left": (0, 1), "right": (0, -1)}[direction]
    matching = 0
    for start in (1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0):
        push = {"time": start, "body": "torso", "force": PUSHES[direction], "duration": 0.2}
        simulated, report, _ = run_track(walk, perturbations=[push])
        assert report["fall"] is not None and report["fall"]["direction"] == direction, (start, report["fall"])
        pos, _ = forward_kinematics(simulated)
        assert pos[-1, 0, 1] < 0.4, start  # it ends on the ground
        matching += sign * (pos[-1, 0, axis] - pos[int(round(start * walk.fps)), 0, axis]) > 0.2
    assert matching >= 6


@pytest.mark.parametrize("direction", ["front", "back", "left", "right"])
def test_tracked_fall_protects_the_head_better_than_a_ragdoll(walk, direction: str) -> None:  # type: ignore[no-untyped-def]
    # Where and how fast the head lands is chaotic in the moment of the push, so the same push is
    # given at seven moments of the walk, and the braced fall must beat the ragdoll on each but at
    # most one, and on the mean. A head that only touches down (under 0.5 m/s) is protected
    # whatever the ragdoll's did: when the ragdoll too barely grazes the floor, which of two
    # touches is the softer is chance.
    tracked, ragdoll = [], []
    for start in (1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0):
        push = {"time": start, "body": "torso", "force": PUSHES[direction], "duration": 0.2}
        tracked.append(run_track(walk, perturbations=[push])[1]["head_impact_speed"] or 0.0)
        ragdoll.append(run_track(walk, perturbations=[push], fall_style="ragdoll")[1]["head_impact_speed"] or 0.0)
    assert max(ragdoll) > 0.5  # the ragdoll hits its head
    assert sum(t <= 0.7 * r or t < 0.5 for t, r in zip(tracked, ragdoll)) >= 6, (tracked, ragdoll)
    assert np.mean(tracked) <= 0.7 * np.mean(ragdoll), (tracked, ragdoll)


def test_falling_references_brace_toward_the_fall() -> None:
    rest = load_rig().skeleton()
    for direction, (axis, sign) in {"front": (2, 1), "back": (2, -1), "left": (0, 1), "right": (0, -1)}.items():
        (fall,) = read_bvh(REPO / "configs" / "motions" / f"fall_{direction}.bvh")
        assert fall.skeleton.names == rest.names and fall.duration_s >= 1.0
        pos, _ = forward_kinematics(fall)
        hands = [fall.skeleton.index(h) for h in ("left_hand", "right_hand")]
        reach = pos[-1, hands, axis] - pos[-1, 0, axis]
        if direction == "back":  # sitting down, the trunk upright, both hands back to take the landing
            assert np.all(reach < -0.1)
            knees = [fall.skeleton.index(k) for k in ("left_lower_leg", "right_lower_leg")]
            assert np.all(pos[-1, knees, 2] - pos[-1, 0, 2] > 0.3)  # the thighs forward: hips folded
            assert pos[-1, fall.skeleton.index("neck"), 2] - pos[-1, 0, 2] < 0.1  # not leaning over the knees
        else:
            assert (sign * reach).max() > 0.3, direction


def test_random_pushes_repeat_with_their_seed(walk) -> None:  # type: ignore[no-untyped-def]
    spec = {"count": 3, "impulse_range": [10.0, 30.0], "seed": 4}
    _, first, _ = run_track(walk, random_pushes=spec)
    _, again, _ = run_track(walk, random_pushes=spec)
    _, other, _ = run_track(walk, random_pushes={**spec, "seed": 5})
    assert len(first["perturbations"]) == 3 and first["perturbations"] == again["perturbations"]
    assert first["perturbations"] != other["perturbations"]
    for push in first["perturbations"]:
        impulse = np.linalg.norm(push["force"]) * push["duration"]
        assert 10.0 <= impulse <= 30.0 and push["force"][1] == 0.0
    assert sum(level["level"] == 2 for level in first["levels"]) >= 3  # each push is felt


def test_an_unstable_or_thrown_simulation_runs_again_with_a_finer_step_and_leaves_no_log_file(walk, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.chdir(tmp_path)
    # Servo stiffness is integrated implicitly: gains a hundred times too stiff and barely damped
    # (which blew up an explicit-stiffness integrator with 5 ms steps) stay stable.
    _, report, warnings = run_track(walk, kp_scale=100.0, kd_scale=0.001)
    assert report["timestep"] == 0.005 and not any("unstable" in w for w in warnings)
    # A 6 kN s blow (a hundred times a hard shove) on the torso does blow up with 5 ms steps.
    # The body is thrown before the numbers blow up: it is simulated again with finer steps and,
    # thrown or blown up again at each, the clip has no result and a one-line reason.
    blow = {"time": 1.0, "body": "torso", "force": [0.0, -3.0e5, 0.0], "duration": 0.02}
    warnings: list[str] = []
    config = build_config(TrackConfig, {"perturbations": [blow]}, "stages.track")
    with pytest.raises(StageError) as raised:
        TrackStage().run({"source": walk}, config, StageContext(clip="walk", input_path=WALK, warn=warnings.append))
    assert any(re.match(r"track: (the body was thrown at |the simulation went unstable at t=)1\.\d+ s .* with a 5 ms step; simulated again with 2\.5 ms", w)
               for w in warnings)
    assert any(w.endswith("with a 1.25 ms step; simulated again with 0.625 ms") for w in warnings)
    assert re.fullmatch(r"track: (the body was thrown at 1\.\d\d s \(hip \d\.\d\d m above the reference's highest, moving at [\d.]+ m/s\)"
                        r"|the simulation went unstable at t=1\.\d+ s \(MuJoCo: .*\); lower stages\.track\.timestep, .*)", str(raised.value))
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


@pytest.mark.parametrize(
    "name",
    [
        "bvh/cmu_cgspeed_02_01_walk.bvh",
        "bvh/cmu_cgspeed_09_03_run.bvh",
        "bvh/bvhtoolbox_walk01.bvh",
        "bvh/cmu_3dsmax_scaled_131_03_hop_meters.bvh",
        "fbx/07_01_cmu.fbx",
        "fbx/09_11_cmu.fbx",
        "gltf/CesiumMan.glb",
        "bvh_iclone/cmu_iclone_002_01_walk.bvh",
        "bvh_iclone/cmu_iclone_002_03_run.bvh",
        # Its mapped arm, driven past its limits, once flipped half a turn between two frames:
        # played back, the flip threw the body.
        "bvh_iclone/cmu_iclone_005_03_dance.bvh",
    ],
)
def test_mapped_real_mocap_tracks_without_falling(name: str) -> None:
    from mocap.pipeline.registry import reader_for
    from mocap.stages.map import MapConfig, MapStage

    from ..conftest import DATA

    path = DATA / name
    source = reader_for(path)(path, ReadOptions(), lambda _: None)[0]
    context = StageContext(clip=path.stem, input_path=path, warn=lambda _: None)
    rig = MapStage().run({"source": source}, MapConfig(), context)["rig"]
    simulated, report, _ = run_track(rig)
    assert report["fall"] is None, report["fall"]
    assert [level["level"] for level in report["levels"]] == [1]
    assert report["hip_height_ratio_min"] >= 0.7
    assert report["first_ground_contact"] == {}  # only the feet touched the ground


def test_a_thrown_body_fails_the_clip_with_one_line_and_writes_no_motion(tmp_path: Path) -> None:
    # A blow from below (600 N s up the trunk) launches the body far above anything the walk does:
    # no body does that by itself, so the clip fails, at every step, and the batch goes on.
    blow = tmp_path / "blow.toml"
    blow.write_text('[[stages.track.perturbations]]\ntime = 1.0\nbody = "torso"\nforce = [0.0, 3000.0, 0.0]\nduration = 0.2\n')
    other = tmp_path / "in"
    other.mkdir()
    (other / "walk.bvh").write_bytes(WALK.read_bytes())
    (other / "again.bvh").write_bytes(WALK.read_bytes())
    out = tmp_path / "out"
    result = run_cli("run", other / "walk.bvh", "-o", out, "--no-cache", "-j", "1", "-c", blow,
                     "--set", 'pipeline.stages=["import","track","export"]')
    assert result.returncode != 0
    summary = json.loads((out / "summary.json").read_text())
    (failure,) = summary["failures"]
    assert re.fullmatch(r"track: the body was thrown at 1\.\d\d s \(hip \d\.\d\d m above the reference's highest, moving at [\d.]+ m/s\)", failure["reason"])
    assert not (out / "walk" / "walk.bvh").exists()
    assert "Traceback" not in result.stderr
    # The same walk without the blow is tracked.
    result = run_cli("run", other / "again.bvh", "-o", out, "--no-cache", "--set", 'pipeline.stages=["import","track","export"]')
    assert result.returncode == 0 and (out / "again" / "again.bvh").exists()


def test_a_capture_s_jitter_is_not_played_back_as_velocity(walk) -> None:  # type: ignore[no-untyped-def]
    # Half a millimetre of marker jitter on the root and a tenth of a degree on the joints,
    # differentiated at the control rate, is a velocity no body has (about 0.05 m/s at the
    # pelvis); the reference's velocities keep the walk's and drop most of that. Its poses are
    # the jittered capture's, untouched.
    character = build_character(load_rig(), timestep_s=0.005)
    rng = np.random.default_rng(7)
    jitter = rng.normal(scale=0.0005, size=walk.root_translation_m.shape)
    axes = rng.normal(size=(*walk.local_rotations_quat_wxyz.shape[:2], 3))
    turns = rot.from_axis_angle(axes / np.linalg.norm(axes, axis=-1, keepdims=True), np.radians(rng.normal(scale=0.1, size=axes.shape[:2])))
    noisy = dataclasses.replace(walk, root_translation_m=walk.root_translation_m + jitter,
                                local_rotations_quat_wxyz=rot.multiply(walk.local_rotations_quat_wxyz, turns))
    clean, jittered = build_reference(walk, character, 100.0), build_reference(noisy, character, 100.0)
    raw_root = np.diff(jittered.root_pos, axis=0) / jittered.dt - np.diff(clean.root_pos, axis=0) / clean.dt
    raw_joints = np.diff(jittered.q, axis=0) / jittered.dt - np.diff(clean.q, axis=0) / clean.dt
    root_error = np.linalg.norm(jittered.root_vel - clean.root_vel, axis=1)[1:].mean()
    joint_error = np.abs(jittered.qdot - clean.qdot)[1:].mean()
    assert root_error < 0.3 * np.linalg.norm(raw_root, axis=1).mean()
    assert joint_error < 0.3 * np.abs(raw_joints).mean()
    # The walk's own velocity survives the filter.
    walk_speed = np.linalg.norm(np.diff(clean.root_pos, axis=0) / clean.dt, axis=1)
    assert abs(np.linalg.norm(clean.root_vel, axis=1)[1:].mean() - walk_speed.mean()) < 0.02 * walk_speed.mean()
    np.testing.assert_allclose(jittered.root_pos[0], clean.root_pos[0] + (jitter[0] @ TO_MUJOCO.T), atol=1e-9)


def test_a_jump_in_the_reference_is_not_played_back_at_its_speed(walk) -> None:  # type: ignore[no-untyped-def]
    from mocap.stages.track.reference import MAX_JOINT_SPEED_RAD_S

    character = build_character(load_rig(), timestep_s=0.005)
    rotations = np.array(walk.local_rotations_quat_wxyz)
    arm = list(walk.skeleton.names).index("right_upper_arm")
    frame = walk.num_frames // 2
    flipped = rotations.copy()
    # Half a turn about the arm's own axis on one frame: a glitch, not a movement.
    flipped[frame:, arm] = rot.multiply(rotations[frame:, arm], np.array([0.0, 1.0, 0.0, 0.0]))
    glitch = dataclasses.replace(walk, local_rotations_quat_wxyz=flipped)
    clean, jumped = build_reference(walk, character, 100.0), build_reference(glitch, character, 100.0)
    assert clean.jumps.sum() == 0
    arm_dofs = np.flatnonzero(character.dof_bone == character.bones.index("right_upper_arm"))
    assert jumped.jumps[arm_dofs].sum() >= 1 and jumped.jumps.sum() == jumped.jumps[arm_dofs].sum()
    assert np.abs(jumped.qdot).max() <= MAX_JOINT_SPEED_RAD_S
    assert np.abs(clean.qdot).max() < MAX_JOINT_SPEED_RAD_S  # a real walk never comes near the cap
    warnings: list[str] = []
    TrackStage().run({"source": glitch}, TrackConfig(), StageContext(clip="walk", input_path=WALK, warn=warnings.append))
    assert any(w.startswith("track: the reference of right_upper_arm jumps (turns faster than 40 rad/s)") for w in warnings)
