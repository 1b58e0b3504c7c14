"""The stance legs' support: what the floor is asked for, and the torques that ask it."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import StageContext
from mocap.pipeline.rig import load_rig
from mocap.pipeline.schema import build_config
from mocap.stages.track import TrackConfig, TrackStage
from mocap.stages.track.body import TO_MUJOCO, build_character
from mocap.stages.track.support import LegSupport

from ..conftest import REPO

WALK = REPO / "configs" / "motions" / "walk.bvh"


@pytest.fixture(scope="module")
def standing():  # type: ignore[no-untyped-def]
    rig = load_rig()
    character = build_character(rig, timestep_s=0.005)
    data = mujoco.MjData(character.model)
    data.qpos[:3] = TO_MUJOCO @ np.array(rig.bones[0].offset_m)
    data.qpos[3] = 1.0
    # Knees bent halfway through their range: a straight leg carries the body by its bones, with
    # no joint torque (its vertical Jacobian is zero).
    knees = character.dofs_of(("left_lower_leg", "right_lower_leg"))
    data.qpos[character.qpos_adr[knees]] = 0.5 * (character.lower[knees] + character.upper[knees])
    mujoco.mj_forward(character.model, data)
    return character, data


def _still_reference(data):  # type: ignore[no-untyped-def]
    """The reference rows the support reads, for one tick: the root where it is, at rest."""
    from types import SimpleNamespace

    return SimpleNamespace(root_pos=data.qpos[None, :3].copy(), root_vel=np.zeros((1, 3)), com_acc=np.zeros((1, 3)))


def test_the_floor_is_asked_to_push_up_within_friction(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    weight = character.total_mass_kg * 9.81
    support = LegSupport(character, weight_fraction=1.0, balance=1.0, friction=0.8, kp=1000.0, kd=0.0)
    here, still = data.qpos[:3].copy(), np.zeros(3)
    np.testing.assert_allclose(support.wanted(data, here, still, still, yielding=False), [0.0, 0.0, weight], atol=1e-9)
    # A reference far ahead: the pull is cut to friction times the vertical.
    ahead = support.wanted(data, here + np.array([5.0, 0.0, 0.0]), still, still, yielding=False)
    assert ahead[0] == pytest.approx(0.8 * ahead[2]) and ahead[1] == pytest.approx(0.0)
    # While a push is taken the legs do not pull the body back.
    assert support.wanted(data, here + np.array([5.0, 0.0, 0.0]), still, still, yielding=True)[0] == 0.0
    # A reference far below: the floor cannot pull down.
    assert support.wanted(data, here - np.array([0.0, 0.0, 5.0]), still, still, yielding=False)[2] == 0.0


def test_the_floor_is_asked_for_what_moves_the_reference_centre_of_mass(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    mass = character.total_mass_kg
    support = LegSupport(character, weight_fraction=1.0, balance=0.0, friction=0.8, kp=0.0, kd=0.0, feed_forward=1.0)
    here, still = data.qpos[:3].copy(), np.zeros(3)
    # Braking at 2 m/s^2 while rising at 3 m/s^2: the floor pushes back and up by m a, on top of the weight.
    wanted = support.wanted(data, here, still, np.array([-2.0, 0.0, 3.0]), yielding=False)
    np.testing.assert_allclose(wanted, [-2.0 * mass, 0.0, mass * (9.81 + 3.0)], rtol=1e-9)
    # In the air (the reference falls freely) nothing is asked; while a push is taken, only the weight.
    np.testing.assert_allclose(support.wanted(data, here, still, np.array([0.0, 0.0, -9.81]), yielding=False), [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(support.wanted(data, here, still, np.array([-2.0, 0.0, 3.0]), yielding=True), [0.0, 0.0, mass * 9.81], rtol=1e-9)


def test_a_sole_gives_a_torque_only_as_far_as_its_centre_of_pressure_stays_under_it(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    model = character.model
    support = LegSupport(character, weight_fraction=1.0, balance=0.0, friction=0.8, kp=0.0, kd=0.0, sole_torque=1.0)
    foot = character.body_id("left_foot")
    sole = int(np.flatnonzero(model.geom_bodyid == foot)[0])
    frame, half, centre = data.geom_xmat[sole].reshape(3, 3), model.geom_size[sole], data.geom_xpos[sole]
    ankle = frame.T @ (data.xpos[foot] - centre)  # the ankle in the sole's frame
    up, load = frame[:, 2] * np.sign(frame[2, 2]), 400.0
    # A torque that a centre of pressure on the sole gives (d x F up, d from the ankle): given whole.
    for forward, across in ((0.05, 0.02), (-0.04, -0.03), (0.12, 0.0)):
        assert -half[0] <= ankle[0] + forward <= half[0] and -half[1] <= ankle[1] + across <= half[1]
        torque = np.cross(frame @ np.array([forward, across, 0.0]), load * up)
        np.testing.assert_allclose(support.sole_torque_of(data, 0, torque, load), torque, atol=1e-9)
    # One that needs the centre of pressure past the toes or the heel: it stops at the sole's edge.
    for forward, edge in ((0.3, half[0] - ankle[0]), (-0.3, -half[0] - ankle[0])):
        torque = np.cross(frame @ np.array([forward, 0.0, 0.0]), load * up)
        expected = np.cross(frame @ np.array([edge, 0.0, 0.0]), load * up)
        np.testing.assert_allclose(support.sole_torque_of(data, 0, torque, load), expected, atol=1e-9)
    # No twist about the sole's normal, and nothing from a foot that carries nothing.
    assert np.dot(support.sole_torque_of(data, 0, 10.0 * up, load), up) == pytest.approx(0.0, abs=1e-12)
    assert support.sole_torque_of(data, 0, np.array([5.0, 5.0, 0.0]), 0.0) == (0.0, 0.0, 0.0)


def test_each_stance_leg_gives_its_share_by_its_jacobian_transpose(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    model = character.model
    weight = character.total_mass_kg * 9.81
    support = LegSupport(character, weight_fraction=1.0, balance=0.0, friction=0.8, kp=0.0, kd=0.0)
    data.qfrc_applied[:] = 0.0
    support.apply(model, data, [0, 1], np.ones(2), _still_reference(data), 0, False)
    torques = data.qfrc_applied.copy()
    # Only leg hinges are driven; nothing acts on the root from outside.
    legs = np.concatenate([character.dof_adr[character.dofs_of(b)] for b in (("left_upper_leg", "left_lower_leg", "left_foot"),
                                                                              ("right_upper_leg", "right_lower_leg", "right_foot"))])
    assert np.all(torques[np.setdiff1d(np.arange(model.nv), legs)] == 0.0) and np.any(torques[legs] != 0.0)
    # The torques are -J^T f for an upward f at each foot, the two adding up to the weight.
    columns = []
    jac = np.zeros((3, model.nv))
    for foot in ("left_foot", "right_foot"):
        mujoco.mj_jacBody(model, data, jac, None, character.body_id(foot))
        side = np.zeros(model.nv)
        dofs = character.dof_adr[character.dofs_of((foot.replace("foot", "upper_leg"), foot.replace("foot", "lower_leg"), foot))]
        side[dofs] = -jac[2, dofs]
        columns.append(side)
    shares, residual, *_ = np.linalg.lstsq(np.array(columns).T, torques, rcond=None)
    assert np.all(shares > 0.3 * weight) and shares.sum() == pytest.approx(weight, rel=1e-6)
    np.testing.assert_allclose(np.array(columns).T @ shares, torques, atol=1e-6)
    data.qfrc_applied[:] = 0.0


def test_the_legs_carry_what_the_root_assist_carried_on_the_walk() -> None:
    walk = read_bvh(WALK)[0]

    def track(**settings):  # type: ignore[no-untyped-def]
        config = build_config(TrackConfig, settings, "stages.track")
        return TrackStage().run({"source": walk}, config, StageContext(clip="walk", input_path=WALK, warn=lambda _: None))["tracking"].data

    without, with_legs = track(leg_support=0.0, leg_balance=0.0), track()
    assert with_legs["fall"] is None and without["fall"] is None
    assist, before = with_legs["root_assist"], without["root_assist"]
    # The vertical assist nearly vanishes and the whole assist falls by more than a third.
    assert abs(assist["vertical_mean_fraction_of_weight"]) < 0.3 * before["vertical_mean_fraction_of_weight"]
    assert assist["mean_fraction_of_weight"] < 0.66 * before["mean_fraction_of_weight"]
    assert with_legs["mpjpe_m"]["lower_body"] <= without["mpjpe_m"]["lower_body"]
    assert with_legs["max_penetration_m"] <= 0.005


def test_a_run_puts_the_model_back_even_when_it_blows_up() -> None:
    from mocap.pipeline.conventions import SEGMENTS
    from mocap.stages.track.kinematics import frames
    from mocap.stages.track.reference import build_reference, model_states
    from mocap.stages.track.simulate import Push, Unstable, simulate

    walk = read_bvh(WALK)[0]
    character = build_character(load_rig(), timestep_s=0.005)
    model = character.model
    fields = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping", "geom_friction", "geom_pos")
    before = {name: getattr(model, name).copy() for name in fields}
    reference = build_reference(walk, character, 100.0)
    # The left foot rolled 6 degrees throughout: its sole is fitted for the run, and put back.
    roll = character.dofs_of(("left_foot",))[1]
    q = reference.q.copy()
    q[:, roll] += 0.1
    body_quat = frames(model, model_states(character, reference.root_pos, reference.root_quat, q))[2]
    reference = dataclasses.replace(reference, q=q, body_quat=body_quat)
    result = simulate(character, reference, nstep=2, segments=SEGMENTS, fit_soles=True)
    assert result.soles["left_foot"]["lowered_mm"] > 3.0 and result.soles["right_foot"]["lowered_mm"] == 0.0
    for name in fields:
        np.testing.assert_array_equal(getattr(model, name), before[name], err_msg=name)
    # A blow that throws the body ends the run with an error, and the model is still as it was.
    blow = Push(start=1.0, duration=0.02, body="torso", force_world=np.array([0.0, 0.0, 3.0e5]), segment="torso")
    with pytest.raises(Unstable):
        simulate(character, reference, nstep=2, segments=SEGMENTS, pushes=[blow], fit_soles=True)
    for name in fields:
        np.testing.assert_array_equal(getattr(model, name), before[name], err_msg=name)


def test_a_stance_leg_s_change_puts_the_pelvis_on_its_reference_over_the_foot_where_it_stands(standing) -> None:  # type: ignore[no-untyped-def]
    from mocap.stages.track.stance_legs import leg_change
    from mocap.stages.track.support import LEGS

    character, data = standing
    model = character.model
    foot = character.body_id("left_foot")
    leg = character.dofs_of(LEGS[0])
    cols = np.ascontiguousarray(character.dof_adr[leg])
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacBody(model, data, jacp, None, foot)
    planted = data.xpos[foot].copy()
    # The reference's pelvis is 3 cm ahead, 1 cm to the side and 2 cm lower, turned 5 degrees
    # about the vertical; its leg angles are the body's own.
    ref_pos = data.xpos[1] + np.array([0.03, 0.01, -0.02])
    ref_quat = np.zeros(4)
    mujoco.mju_mulQuat(ref_quat, np.array([np.cos(0.04363), 0.0, 0.0, np.sin(0.04363)]), data.xquat[1])
    ref_mat = np.zeros(9)
    mujoco.mju_quat2Mat(ref_mat, ref_quat)
    q_now = data.qpos[character.qpos_adr[leg]].copy()
    change = np.zeros(len(leg))
    leg_change(jacp, cols, data.xmat[1].copy(), data.xpos[1].copy(), ref_mat, ref_pos, planted, q_now, q_now.copy(), 0.001, change)

    def foot_at(angles: np.ndarray) -> np.ndarray:  # the foot with the pelvis on its reference
        probe = mujoco.MjData(model)
        probe.qpos[:] = data.qpos
        probe.qpos[:3], probe.qpos[3:7] = ref_pos, ref_quat
        probe.qpos[character.qpos_adr[leg]] = angles
        mujoco.mj_kinematics(model, probe)
        return probe.xpos[foot].copy()

    assert np.linalg.norm(foot_at(q_now) - planted) > 0.03  # the reference's angles would move the foot
    assert np.linalg.norm(foot_at(q_now + change) - planted) < 0.003  # the changed ones keep it where it stands


def test_the_feed_forward_and_the_stance_legs_take_over_from_the_root_assist_on_the_walk() -> None:
    walk = read_bvh(WALK)[0]

    def track(**settings):  # type: ignore[no-untyped-def]
        config = build_config(TrackConfig, settings, "stages.track")
        return TrackStage().run({"source": walk}, config, StageContext(clip="walk", input_path=WALK, warn=lambda _: None))["tracking"].data

    before, now = track(leg_feed_forward=0.0, stance_ik=0.0, leg_balance=0.5), track()
    assert before["fall"] is None and now["fall"] is None
    # The floor gives the walk's braking and push-off, and the stance legs hold the pelvis on its
    # reference: the assist falls by more than a third, its horizontal part most.
    assert now["root_assist"]["mean_fraction_of_weight"] < 0.66 * before["root_assist"]["mean_fraction_of_weight"]
    assert now["root_assist"]["horizontal_mean_fraction_of_weight"] < 0.66 * before["root_assist"]["horizontal_mean_fraction_of_weight"]
    assert now["mpjpe_m"]["lower_body"] <= 0.012 and now["mpjpe_m"]["upper_body"] <= 0.01


def _box_corners(model, data, geom):  # type: ignore[no-untyped-def]
    """The world positions ``(8, 3)`` of a box geom's corners."""
    half = model.geom_size[geom]
    corners = np.array([[sx * half[0], sy * half[1], sz * half[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return data.geom_xpos[geom] + corners @ data.geom_xmat[geom].reshape(3, 3).T


def test_a_tilted_planted_foot_gets_a_sole_under_its_ankle_as_the_reference_stands() -> None:
    """A reference standing on a foot rolled and another pitched (each on a corner or an edge of
    its box): in that pose each fitted box's centre is as far ahead of the ankle as the rig's, and
    as high as a box lying flat on the reference's lowest corner would have it."""
    from types import SimpleNamespace

    from mocap.stages.track.kinematics import frames
    from mocap.stages.track.reference import model_states
    from mocap.stages.track.sole_fit import fit_soles

    rig = load_rig()
    character = build_character(rig, timestep_s=0.005)
    model = character.model
    saved = model.geom_pos.copy()
    ticks = 40
    q = np.zeros((ticks, len(character.kp)))
    _, left_roll = character.dofs_of(("left_foot",))
    right_pitch, _ = character.dofs_of(("right_foot",))
    q[:, left_roll], q[:, right_pitch] = 0.1, -0.07
    root_pos = np.tile(TO_MUJOCO @ np.array(rig.bones[0].offset_m), (ticks, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (ticks, 1))
    _, _, body_quat = frames(model, model_states(character, root_pos, root_quat, q))
    reference = SimpleNamespace(dt=0.01, q=q, root_pos=root_pos, root_quat=root_quat, body_quat=body_quat)
    data = mujoco.MjData(model)
    data.qpos[:3], data.qpos[3:7], data.qpos[character.qpos_adr] = root_pos[0], root_quat[0], q[0]
    mujoco.mj_kinematics(model, data)
    feet = [character.body_id("left_foot"), character.body_id("right_foot")]
    boxes = [int(np.flatnonzero(model.geom_bodyid == foot)[0]) for foot in feet]
    lowest = [float(_box_corners(model, data, box)[:, 2].min()) for box in boxes]
    tilts = [float(np.degrees(np.arccos(data.geom_xmat[box].reshape(3, 3)[2, 2]))) for box in boxes]  # the box's up axis from the world's
    ahead = [float(np.hypot(*model.geom_pos[box][:2])) for box in boxes]  # the rig's box centre ahead of the ankle (its frame: +Z up)
    try:
        fit = fit_soles(character, reference, np.ones((ticks, 2), dtype=bool))
        np.testing.assert_allclose(fit.tilts_deg, tilts, atol=1e-6)
        assert min(tilts) > 3.0 and min(fit.lifts_m) > 0.002  # both stood on a corner or an edge, their ankles raised
        fit.apply(character)
        mujoco.mj_kinematics(model, data)
        for foot, box, low, forward in zip(feet, boxes, lowest, ahead):
            centre = data.geom_xpos[box]
            np.testing.assert_allclose(centre[2], low + model.geom_size[box].min(), atol=1e-9)
            np.testing.assert_allclose(np.hypot(*(centre - data.xpos[foot])[:2]), forward, atol=1e-9)
    finally:
        model.geom_pos[:] = saved


def test_the_assist_s_recorded_force_is_the_one_the_body_got() -> None:
    """With the servos integrated implicitly, what a physics step applies is the servos' force at
    the state the step ends in. The recorded assist and the contacts' forces together account for
    the body's change of horizontal momentum over the walk (no other force acts horizontally;
    the level-1 playback keeps the centre of mass's velocity, :func:`test_playback_sets_the_pose_
    and_leaves_the_centre_of_mass_moving_as_it_was`); the force at each step's start, which MuJoCo
    reports as ``actuator_force``, does not."""
    from mocap.pipeline.conventions import SEGMENTS
    from mocap.stages.track import simulate as loop
    from mocap.stages.track.reference import build_reference

    character = build_character(load_rig(), timestep_s=0.005)
    model = character.model
    reference = build_reference(read_bvh(WALK)[0], character, 100.0)
    contact, reported, momentum = [], [], []
    step = mujoco.mj_step

    def com_momentum(data):  # type: ignore[no-untyped-def]
        probe = mujoco.MjData(model)
        probe.qpos[:], probe.qvel[:] = data.qpos, data.qvel
        mujoco.mj_kinematics(model, probe)
        mujoco.mj_comPos(model, probe)
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSubtreeCom(model, probe, jac, 1)
        return character.total_mass_kg * (jac @ probe.qvel)[:2]

    def recording(m, data, nstep=1):  # type: ignore[no-untyped-def]
        if not momentum:
            momentum.append(com_momentum(data))
        for _ in range(nstep):
            step(m, data)
            contact.append(data.qfrc_constraint[:2].copy())  # the slides are the world's axes: the contacts' total force
            reported.append(data.actuator_force[-3:-1].copy())
        momentum[1:] = [com_momentum(data)]

    mujoco.mj_step = recording
    try:
        result = loop.simulate(character, reference, nstep=2, segments=SEGMENTS)
    finally:
        mujoco.mj_step = step
    assert result.fall is None
    h, weight, duration = model.opt.timestep, character.total_mass_kg * 9.81, reference.ticks * reference.dt
    change = momentum[1] - momentum[0]
    contacts = np.sum(contact, axis=0) * h
    recorded = result.assist_xyz_n[:, :2].sum(axis=0) * reference.dt
    at_start = np.sum(reported, axis=0) * h
    # Within a hundredth of the body weight on the mean; the force at the steps' start is further off.
    assert np.all(np.abs(contacts + recorded - change) < 0.01 * weight * duration)
    assert np.max(np.abs(contacts + at_start - change)) > 2.0 * np.max(np.abs(contacts + recorded - change))


def _carried_reference(character, ticks: int, accel: float):  # type: ignore[no-untyped-def]
    """The rig in its rest pose, soles flat on the floor, carried forward (+x) at a constant
    acceleration ``accel`` (m/s^2), as MuJoCo places its bodies; and, at rest, its centre of mass
    ``(3,)`` and its heels' x (the soles' rearmost corners)."""
    from types import SimpleNamespace

    model = character.model
    data = mujoco.MjData(model)
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    soles = [_box_corners(model, data, character.geom_of(f)) for f in ("left_foot", "right_foot")]
    lift = -min(float(c[:, 2].min()) for c in soles)
    mujoco.mj_comPos(model, data)
    com = data.subtree_com[1] + [0.0, 0.0, lift]
    heels = min(float(c[:, 0].min()) for c in soles)
    dt = 0.01
    shift = np.zeros((ticks, 1, 3))
    shift[:, 0, 0] = 0.5 * accel * (np.arange(ticks) * dt) ** 2
    shift[:, 0, 2] = lift
    body_pos = data.xpos[None, 1:] + shift
    reference = SimpleNamespace(ticks=ticks, dt=dt, body_pos=body_pos, body_quat=np.repeat(data.xquat[None, 1:], ticks, axis=0),
                                root_pos=body_pos[:, 0].copy())
    return reference, com, heels


def test_a_reference_standing_still_asks_nothing_of_its_soles_and_one_carried_along_asks_for_its_acceleration() -> None:
    from mocap.stages.track.reference_balance import balance_demand, zero_moment_points

    character = build_character(load_rig(), timestep_s=0.005)
    still, _, _ = _carried_reference(character, 100, 0.0)
    demand = balance_demand(character, still)
    assert demand["standing_fraction_of_ticks"] == 1.0
    assert demand["zmp_outside_fraction_of_standing"] == 0.0 and demand["implied_force_mean_fraction_of_weight"] == 0.0
    # Carried forward at 3 m/s^2 the body's gravity and inertia balance about the point h a / g
    # behind its centre of mass (h its height): behind its heels, by as much as the feet say.
    accel = 3.0
    carried, com, heels = _carried_reference(character, 100, accel)
    zmp, vertical = zero_moment_points(character, carried)
    travelled = carried.body_pos[:, 0, 0] - carried.body_pos[0, 0, 0]
    expected = com[0] + travelled - com[2] * accel / 9.81
    inner = slice(1, 99)
    np.testing.assert_allclose(zmp[inner, 0], expected[inner], atol=1e-3)
    np.testing.assert_allclose(zmp[inner, 1], com[1], atol=1e-3)
    np.testing.assert_allclose(vertical[inner], character.total_mass_kg * 9.81, rtol=1e-6)
    behind = heels - (com[0] - com[2] * accel / 9.81)  # the same at every tick: the feet travel too
    assert behind > 0.1
    demand = balance_demand(character, carried)
    assert demand["zmp_outside_fraction_of_standing"] > 0.6
    assert demand["zmp_outside_median_m"] == pytest.approx(behind, abs=0.005)
    # The least force at the pelvis that moves the balance point back under the heels.
    assert demand["implied_force_p90_fraction_of_weight"] == pytest.approx(behind / carried.root_pos[50, 2], rel=0.05)
