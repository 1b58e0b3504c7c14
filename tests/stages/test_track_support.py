"""The stance legs' support: what the floor is asked for, and the torques that ask it."""

from __future__ import annotations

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


def test_the_floor_is_asked_to_push_up_within_friction(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    weight = character.total_mass_kg * 9.81
    support = LegSupport(character, weight_fraction=1.0, balance=1.0, friction=0.8, kp=1000.0, kd=0.0)
    here = data.qpos[:3].copy()
    np.testing.assert_allclose(support.wanted(data, here, np.zeros(3), yielding=False), [0.0, 0.0, weight], atol=1e-9)
    # A reference far ahead: the pull is cut to friction times the vertical.
    ahead = support.wanted(data, here + np.array([5.0, 0.0, 0.0]), np.zeros(3), yielding=False)
    assert ahead[0] == pytest.approx(0.8 * ahead[2]) and ahead[1] == pytest.approx(0.0)
    # While a push is taken the legs do not pull the body back.
    assert support.wanted(data, here + np.array([5.0, 0.0, 0.0]), np.zeros(3), yielding=True)[0] == 0.0
    # A reference far below: the floor cannot pull down.
    assert support.wanted(data, here - np.array([0.0, 0.0, 5.0]), np.zeros(3), yielding=False)[2] == 0.0


def test_each_stance_leg_gives_its_share_by_its_jacobian_transpose(standing) -> None:  # type: ignore[no-untyped-def]
    character, data = standing
    model = character.model
    weight = character.total_mass_kg * 9.81
    support = LegSupport(character, weight_fraction=1.0, balance=0.0, friction=0.8, kp=0.0, kd=0.0)
    data.qfrc_applied[:] = 0.0
    support.apply(model, data, [0, 1], np.ones(2), data.qpos[:3].copy(), np.zeros(3), False)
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
    from mocap.stages.track.reference import build_reference
    from mocap.stages.track.simulate import Push, Unstable, simulate

    walk = read_bvh(WALK)[0]
    character = build_character(load_rig(), timestep_s=0.005)
    model = character.model
    fields = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping", "geom_friction")
    before = {name: getattr(model, name).copy() for name in fields}
    reference = build_reference(walk, character, 100.0)
    simulate(character, reference, nstep=2, segments=SEGMENTS)
    for name in fields:
        np.testing.assert_array_equal(getattr(model, name), before[name], err_msg=name)
    # A blow that throws the body ends the run with an error, and the model is still as it was.
    blow = Push(start=1.0, duration=0.02, body="torso", force_world=np.array([0.0, 0.0, 3.0e5]), segment="torso")
    with pytest.raises(Unstable):
        simulate(character, reference, nstep=2, segments=SEGMENTS, pushes=[blow])
    for name in fields:
        np.testing.assert_array_equal(getattr(model, name), before[name], err_msg=name)
