"""The track loop's parts one by one: levels, falls, playback, the feet's grip, the contact log, the
compiled kinematics and the assist's orientation error."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline.conventions import SEGMENTS
from mocap.pipeline.errors import StageError
from mocap.pipeline.rig import load_rig
from mocap.stages.track.assist import orientation_error
from mocap.stages.track.body import TO_MUJOCO, build_character
from mocap.stages.track.contacts import ContactLog, FootGrip, Grip
from mocap.stages.track.falls import TrackedFall, fall_gains, relaxed
from mocap.stages.track.kinematics import frames
from mocap.stages.track.levels import Levels, LevelState
from mocap.stages.track.playback import Playback
from mocap.stages.track.reference import build_reference

from ..conftest import REPO

WALK = REPO / "configs" / "motions" / "walk.bvh"


@pytest.fixture(scope="module")
def walk():  # type: ignore[no-untyped-def]
    character = build_character(load_rig(), timestep_s=0.005)
    return character, build_reference(read_bvh(WALK)[0], character, 100.0)


def _state(character) -> LevelState:  # type: ignore[no-untyped-def]
    upper = character.dofs_of(("hip_to_torso", "torso") + tuple(b for s in ("head", "left_arm", "right_arm") for b in SEGMENTS[s]))
    return LevelState(Levels(settle_threshold=0.4, torso_threshold=2.0, settle_s=0.3), upper,
                      {name: character.dofs_of(bones) for name, bones in SEGMENTS.items()})


def test_a_hit_segment_is_taken_physically_until_it_settles(walk) -> None:  # type: ignore[no-untyped-def]
    character, _ = walk
    state = _state(character)
    vadr = character.dof_adr
    arm = state.segment_dofs["right_arm"]
    qdot_ref = np.zeros(len(character.kp))
    qvel = np.zeros(character.model.nv)
    peaks: dict[str, float] = {}
    per_joint = 1.0 / math.sqrt(len(arm))
    qvel[vadr[arm]] = per_joint  # v_d = 1 rad/s over the arm's joints: above settle, below torso
    state.react({"right_arm"}, qdot_ref, qvel, vadr, 0.0, peaks)
    assert state.level == 2 and set(state.active) == {"right_arm"} and not state.torso_on
    assert peaks["right_arm"] == pytest.approx(1.0)
    # The arm's servos leave the stiff playback; the rest of the upper body keeps it.
    kp, kd = state.upper_gains(character.kp, character.kd)
    assert not np.isin(arm, state.following).any() and len(state.following) == len(state.upper) - len(arm)
    np.testing.assert_allclose(kp[arm], character.kp[arm])
    np.testing.assert_allclose(kp[state.following], 4.0 * character.kp[state.following])
    # A deviation above the torso threshold takes the torso too.
    qvel[vadr[arm]] = 3.0 * per_joint
    state.react(set(), qdot_ref, qvel, vadr, 0.1, peaks)
    assert state.torso_on
    # Settled (below 0.4 rad/s) for 0.3 s: back to level 1, and the torso with it.
    qvel[vadr[arm]] = 0.0
    for t in (0.2, 0.3, 0.4):
        state.react(set(), qdot_ref, qvel, vadr, t, peaks)
    assert state.level == 2  # settled since 0.2 s: 0.3 s are not over at 0.4 s
    state.react(set(), qdot_ref, qvel, vadr, 0.55, peaks)
    assert state.level == 1 and not state.active and not state.torso_on


def test_the_level_state_reports_each_change_once(walk) -> None:  # type: ignore[no-untyped-def]
    character, _ = walk
    state = _state(character)
    assert state.changed() == (1, None, False)
    assert state.changed() is None
    state.active["left_arm"] = -1.0
    state.level = 2
    assert state.changed() == (2, "left_arm", False)


def test_a_fall_blends_from_the_pose_into_its_reference_and_braces_again() -> None:
    falls = {way: np.full((50, 3), value) for way, value in (("front", 1.0), ("left", -1.0))}
    heading = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))  # MuJoCo: forward +X, left +Y
    fall = TrackedFall(falls, "front", tick=10, pose=np.zeros(3), heading=heading, rebrace_deg=15.0)
    np.testing.assert_allclose(fall.targets(10, 0.01, 0.3), 0.0)
    np.testing.assert_allclose(fall.targets(25, 0.01, 0.3), 0.5)  # half-way, smoothstep(0.5) = 0.5
    np.testing.assert_allclose(fall.targets(40, 0.01, 0.3), 1.0)
    # The trunk leans 10 degrees to the left: not enough; 20 degrees: it braces for the left.
    lean = lambda deg: np.array([0.0, math.sin(math.radians(deg)), math.cos(math.radians(deg))])  # noqa: E731
    assert fall.rebrace(lean(10.0), 40, np.full(3, 0.7)) is None
    assert fall.rebrace(lean(20.0), 41, np.full(3, 0.7)) == "left"
    assert fall.braced == ["front", "left"]
    np.testing.assert_allclose(fall.targets(41, 0.01, 0.3), 0.7)  # from the pose it had then
    assert fall.rebrace(lean(30.0), 42, np.zeros(3)) is None  # braced for that way already


def test_a_fall_softens_the_servos_and_relaxes_them_late() -> None:
    levels = Levels()
    kp, kd = np.array([100.0, 400.0]), np.array([10.0, 20.0])
    soft_kp, soft_kd = fall_gains(kp, kd, "tracked", levels)
    np.testing.assert_allclose(soft_kp, 0.5 * kp)
    np.testing.assert_allclose(soft_kd, math.sqrt(0.5) * kd)
    limp_kp, limp_kd = fall_gains(kp, kd, "ragdoll", levels)
    assert not limp_kp.any() and np.allclose(limp_kd, 0.02 * kd)
    assert relaxed(1.9, levels) is None
    assert relaxed(2.5, levels) == pytest.approx(0.5)
    assert relaxed(10.0, levels) == pytest.approx(levels.fall_relax_to)


def test_playback_sets_the_pose_and_leaves_the_centre_of_mass_moving_as_it_was(walk) -> None:  # type: ignore[no-untyped-def]
    character, reference = walk
    model = character.model
    data = mujoco.MjData(model)
    tick = 120
    data.qpos[:3], data.qpos[3:7] = reference.root_pos[tick], reference.root_quat[tick]
    data.qpos[character.qpos_adr] = reference.q[tick]
    data.qvel[:3] = reference.root_vel[tick]
    arms = character.dofs_of(SEGMENTS["left_arm"] + SEGMENTS["right_arm"])
    data.qvel[character.dof_adr[arms]] = 2.0  # swinging 2 rad/s faster than the reference
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    com_velocity = data.subtree_linvel[1].copy()
    playback = Playback(character, reference)
    playback.follow(arms)
    playback.apply(model, data, tick)
    np.testing.assert_array_equal(data.qvel[character.dof_adr[arms]], reference.qdot[tick, arms])
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    # The arms swing at the reference's speed; the body's centre of mass does not change its course
    # (the root took up what the arms' change of speed would have pushed it by).
    assert np.abs(data.qvel[:3] - reference.root_vel[tick]).max() > 0.05
    np.testing.assert_allclose(data.subtree_linvel[1], com_velocity, atol=1e-9)


def test_a_foot_grips_while_its_reference_is_planted_and_both_grip_in_a_fall(walk) -> None:  # type: ignore[no-untyped-def]
    character, reference = walk
    grip = FootGrip(character, reference, Grip())
    assert character.model.geom_friction[character.model.geom("ground").id, 0] == pytest.approx(0.2)
    planted, swinging = grip.friction[:, 0] == 1.0, grip.friction[:, 0] <= 0.2 + 1e-9
    assert 0.3 < planted.mean() < 0.9 and swinging.any()  # a walk: stance and swing by turns
    tick = int(np.flatnonzero(planted[1:])[0]) + 1
    on_ground = np.zeros(character.model.nbody - 1, dtype=bool)
    assert grip.stance(tick, on_ground) == []  # planted in the reference, but not on the ground
    on_ground[[character.body_id("left_foot") - 1, character.body_id("right_foot") - 1]] = True
    assert 0 in grip.stance(tick, on_ground)
    swing_tick = int(np.flatnonzero(swinging)[0])
    assert 0 not in grip.stance(swing_tick, on_ground)
    grip.grip_from(swing_tick)
    assert (grip.friction[swing_tick:] == 1.0).all()


def test_a_foot_carries_the_body_from_a_little_before_its_reference_is_planted_to_a_little_after(walk) -> None:  # type: ignore[no-untyped-def]
    character, reference = walk
    reach = 0.1
    grip = FootGrip(character, reference, Grip(support_reach_s=reach))
    on_ground = np.zeros(character.model.nbody - 1, dtype=bool)
    on_ground[[character.body_id("left_foot") - 1, character.body_id("right_foot") - 1]] = True
    planted = np.array([0 in grip.stance(t, on_ground) for t in range(reference.ticks)])
    carrying = np.array([0 in grip.supporting(t, on_ground) for t in range(reference.ticks)])
    assert carrying[planted].all() and (carrying & ~planted).any()
    # Every carrying tick is within the reach of a planted one, and the ticks just outside it are not carrying.
    ticks = int(round(reach / reference.dt))
    near = np.array([planted[max(0, t - ticks): t + ticks + 1].any() for t in range(reference.ticks)])
    np.testing.assert_array_equal(carrying, near)
    # A foot in the air carries nothing, whatever its reference does.
    assert grip.supporting(int(np.flatnonzero(planted)[0]), np.zeros_like(on_ground)) == []
    # No reach: the carrying feet are the stance feet.
    strict = FootGrip(character, reference, Grip(support_reach_s=0.0))
    assert all(strict.supporting(t, on_ground) == strict.stance(t, on_ground) for t in range(reference.ticks))


def test_the_contact_log_records_the_bones_on_the_ground_and_their_first_touch() -> None:
    rig = load_rig()
    character = build_character(rig, timestep_s=0.005)
    model = character.model
    data = mujoco.MjData(model)
    data.qpos[:3] = TO_MUJOCO @ np.array(rig.bones[0].offset_m)
    data.qpos[3] = 1.0
    mujoco.mj_forward(model, data)
    log = ContactLog(character, ticks=3)
    log.record(model, data, 0, 0.01)
    feet = [character.body_id("left_foot") - 1, character.body_id("right_foot") - 1]
    assert log.ground_contact[0, feet].all() and log.ground_contact[0].sum() == 2
    assert log.first_contact == {}  # the feet are not listed
    # The body lowered 2 cm: deeper, and still only the feet.
    data.qpos[2] -= 0.02
    mujoco.mj_forward(model, data)
    log.record(model, data, 1, 0.02)
    assert log.max_penetration_m > 0.015 and log.first_contact == {}
    # Lying on its back: the pelvis, the trunk and the head touch, with the time of their first touch.
    data.qpos[2] = 0.05
    data.qpos[3:7] = [math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0]  # pitched 90 degrees back
    mujoco.mj_forward(model, data)
    log.record(model, data, 2, 0.03)
    assert {"hip", "torso", "neck"} <= set(log.first_contact) and set(log.first_contact.values()) == {0.03}


def test_each_character_has_a_model_of_its_own() -> None:
    # Characters are compiled once and copied: what one run changes in its model (gains, the
    # feet's friction) must not reach another's, and the shared arrays cannot be changed at all.
    rig = load_rig()
    first, second = build_character(rig, timestep_s=0.005), build_character(rig, timestep_s=0.005)
    assert first.model is not second.model
    friction = float(second.model.geom_friction[1, 0])
    first.model.geom_friction[1, 0] = friction + 0.5
    first.model.actuator_gainprm[0, 0] *= 3.0
    assert second.model.geom_friction[1, 0] == friction
    assert second.model.actuator_gainprm[0, 0] == pytest.approx(second.kp[0])
    assert build_character(rig, timestep_s=0.005).model.geom_friction[1, 0] == friction
    with pytest.raises(ValueError):
        first.kp[0] = 0.0
    # Another step is another model.
    assert build_character(rig, timestep_s=0.0025).model.opt.timestep == 0.0025


@pytest.mark.parametrize("rig", ["paper18", "anthro18"])
def test_the_compiled_kinematics_agree_with_mujocos(rig: str) -> None:
    """Over random states (the root anywhere, every hinge over two turns' range), the bodies'
    origins, centres of mass and orientations are MuJoCo's own (``mj_kinematics``), to rounding."""
    model = build_character(load_rig(rig), timestep_s=0.005).model
    rng = np.random.default_rng(3)
    qpos = np.zeros((40, model.nq))
    qpos[:, :3] = rng.normal(size=(40, 3))
    turn = rng.normal(size=(40, 4))
    qpos[:, 3:7] = turn / np.linalg.norm(turn, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(-2.0, 2.0, size=(40, model.nq - 7))
    origins, centres, rotations = frames(model, qpos)
    data = mujoco.MjData(model)
    for state, origin, centre, rotation in zip(qpos, origins, centres, rotations):
        data.qpos[:] = state
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(origin, data.xpos[1:], atol=1e-12)
        np.testing.assert_allclose(centre, data.xipos[1:], atol=1e-12)
        np.testing.assert_allclose(np.abs(np.einsum('bk,bk->b', rotation, data.xquat[1:])), 1.0, atol=1e-12)  # the same rotation, either sign


def test_the_compiled_kinematics_refuse_a_joint_away_from_its_bodys_origin() -> None:
    """The walk assumes every joint at its body's origin: a model with one elsewhere is refused,
    not walked wrongly."""
    model = build_character(load_rig(), timestep_s=0.005).model
    model.jnt_pos[10] = (0.0, 0.0, 0.01)
    with pytest.raises(StageError, match="joints at their origins"):
        frames(model, np.zeros((2, model.nq)))


def test_the_orientation_error_is_mujocos_quaternion_difference() -> None:
    """The assist's compiled orientation error is MuJoCo's ``mju_subQuat`` (the rotation vector
    from one orientation to another), also past a half turn."""
    rng = np.random.default_rng(5)
    got, want = np.zeros(3), np.zeros(3)
    for _ in range(200):
        a, b = rng.normal(size=4), rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        orientation_error(a, b, got)
        mujoco.mju_subQuat(want, a, b)
        np.testing.assert_allclose(got, want, atol=1e-12)
