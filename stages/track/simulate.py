"""The simulation loop of the three-level tracking method.

Per control tick (``k`` physics steps of ``mj_step(..., nstep=k)``):

- targets: servo setpoints ``ctrl = q_d + (kd / kp) qdot_d`` (the velocity target folded in);
- level 1: the upper body plays the reference (its joints are set to the reference pose and
  velocity before the tick, and held by stiff servos within it); the lower body is PD-tracked
  against gravity, friction and the ground, with the root assist holding the pelvis to the
  reference root (a capped virtual force and torque, its impulse logged; its horizontal pull
  yields to a push on the trunk). Each foot grips while its reference foot is planted and slides
  while it swings (:class:`Grip`);
- level 2: a perturbation hits a segment; while it or its aftermath makes the segment's joint
  velocities deviate (v_d = |v_r - v_f| above ``settle_threshold``), that segment is PD-tracked with
  its nominal gains, and the torso too when v_d exceeds ``torso_threshold``; after ``settle_s`` below
  the settle threshold the segment returns to level 1;
- level 3: balance is lost (see :mod:`.balance`); the assist lets go and the current pose is blended
  into a falling reference (eq. 5, slerp per joint) that is PD-tracked until the body rests, or, with
  ``fall_style = "ragdoll"``, every servo goes limp. A body that goes over another way than it
  started to (a push from the front stops the walk, then the body tips forward out of its
  crouch) braces again: once the trunk leans ``rebrace_deg`` toward a direction it has not
  braced for yet, the current pose is blended into that direction's falling reference. Two
  seconds into the fall the servos relax: the body lies down rather than holding itself up.

Everything is deterministic: no wall clock, no global random state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from mocap.pipeline.errors import StageError

from .assist import RootAssist
from .balance import heading_frame, way
from .body import ROOT_POS, ROOT_QUAT, ROOT_VEL, Character, set_gains
from .reference import Reference
from .support import LegSupport

__all__ = ["Push", "Assist", "Grip", "Levels", "Result", "Unstable", "Thrown", "simulate"]


class Unstable(StageError):
    """The physics blew up (MuJoCo reset the state); the stage may try a smaller step."""


class Thrown(Unstable):
    """The body was thrown: its hip rose far above the reference's highest, or it moved far faster
    than the reference ever does. No body does that by itself; the stage may try a smaller step
    and, if it is thrown again, the clip fails."""


#: How far the hip may rise above the reference's highest hip (m) before the body counts as thrown.
THROWN_RISE_M = 0.25
#: How much faster than the reference's fastest the pelvis may move (m/s) before it counts as thrown.
THROWN_EXTRA_SPEED_M_S = 6.0


UPPER_SEGMENTS = ("head", "left_arm", "right_arm")


@dataclass(frozen=True)
class Push:
    """A force on a body from ``start`` for ``duration`` seconds, in the world frame (MuJoCo)."""

    start: float
    duration: float
    body: str
    force_world: np.ndarray
    segment: str


@dataclass(frozen=True, kw_only=True)
class Assist:
    """The root assist: a PD pull of the pelvis toward the reference root, capped.

    ``max_force_fraction`` caps the vertical force at that fraction of body weight (0 turns the
    assist off) and ``horizontal_fraction`` the horizontal force (a strong push overcomes it);
    ``max_torque_nm`` caps the torque. The horizontal pull lets go while a perturbation on the
    trunk acts and for ``yield_s`` after it: the body takes such a push itself.
    """

    max_force_fraction: float = 1.0
    horizontal_fraction: float = 0.25
    max_torque_nm: float = 500.0
    frequency_hz: float = 2.0
    damping_ratio: float = 1.0
    orientation_kp: float = 1000.0
    orientation_kd: float = 150.0
    orientation_firm: float = 4.0  # the orientation stiffness's multiple while the pelvis is on its reference
    orientation_relax_m: float = 0.05  # horizontal drift at which it is back to orientation_kp
    yield_s: float = 0.6  # how long after a perturbation the horizontal pull stays off
    leg_support: float = 0.0  # fraction of body weight the stance legs carry by their own joint torques (.support)
    leg_balance: float = 0.0  # share of the assist's pull toward the reference root the stance legs give
    leg_friction: float = 0.8  # the legs' horizontal push at most this times their vertical one


@dataclass(frozen=True, kw_only=True)
class Grip:
    """Foot friction that follows the reference.

    A foot grips (``friction``) while the reference's foot is planted and slides
    (``swing_friction``) while it swings: linearly between the two as the reference foot's
    horizontal speed goes from ``planted_m_s`` to ``swinging_m_s``. A swinging foot that scuffs the
    ground then slides on instead of tripping the body (on the CMU walk 02_01 the trips made the
    tracking error 9 cm; 1.6 without them). In a fall (level 3) both feet grip.
    """

    friction: float = 1.0
    swing_friction: float = 0.2
    planted_m_s: float = 0.3
    swinging_m_s: float = 1.0

    def per_tick(self, foot_speed: np.ndarray) -> np.ndarray:
        """Friction ``(T, F)`` for reference foot speeds ``(T, F)`` in m/s."""
        u = np.clip((foot_speed - self.planted_m_s) / max(self.swinging_m_s - self.planted_m_s, 1e-9), 0.0, 1.0)
        return self.friction + (self.swing_friction - self.friction) * u


@dataclass(frozen=True, kw_only=True)
class Levels:
    torso_threshold: float = 2.0  # rad/s, v_d = |v_r - v_f| over the hit segment's joints
    settle_threshold: float = 0.4  # rad/s
    settle_s: float = 0.3
    upper_stiffness: float = 4.0  # gain multiplier of the level-1 upper body
    playback: bool = True  # set the level-1 upper body to the reference pose before each tick
    fall_stiffness: float = 0.5  # gain multiplier while tracking a falling reference
    rebrace_deg: float = 15.0  # trunk lean toward another direction that braces for it (0: never)
    fall_relax_after_s: float = 2.0  # time into a tracked fall after which the servos relax...
    fall_relax_to: float = 0.2  # ...over a second, to this multiple of the fall's gains


@dataclass
class Result:
    """What the loop recorded, at the control rate."""

    qpos: np.ndarray  # (T, nq)
    levels: list[dict] = field(default_factory=list)
    fall: dict | None = None
    assist_impulse_ns: float = 0.0
    first_contact: dict[str, float] = field(default_factory=dict)
    head_impact_speed: float | None = None
    max_penetration_m: float = 0.0
    level_per_tick: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    peak_deviation: dict[str, float] = field(default_factory=dict)  # segment -> largest v_d (rad/s)
    ground_contact: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))  # (T, B) bone on the ground
    assist_force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) the root assist's force
    assist_vertical_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) its vertical part (up positive)
    assist_horizontal_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) the length of its horizontal part
    assist_torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) the length of its orientation torque


def _quiet_mujoco(func: Callable[..., Result]) -> Callable[..., Result]:
    """Run ``func`` with MuJoCo's warning handler silenced: an instability is reported as
    :class:`Unstable`, not written to MUJOCO_LOG.TXT in the working folder."""

    @functools.wraps(func)
    def quiet(*args: Any, **kwargs: Any) -> Result:
        previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda message: None)
        try:
            return func(*args, **kwargs)
        finally:
            mujoco.set_mju_user_warning(previous)

    return quiet


def _check_not_thrown(data: mujoco.MjData, t: float, highest_hip: float, fastest: float) -> None:
    """Raise :class:`Thrown` when the pelvis is far above the reference's highest or far faster
    than ``fastest`` (the reference's fastest, plus what the pushes add; MuJoCo's frame: +Z up)."""
    rise = float(data.qpos[ROOT_POS][2]) - highest_hip
    vx, vy, vz = data.qvel[ROOT_VEL].tolist()
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if rise > THROWN_RISE_M or speed > fastest + THROWN_EXTRA_SPEED_M_S:
        raise Thrown(f"track: the body was thrown at {t:.2f} s (hip {max(rise, 0.0):.2f} m above the reference's highest, "
                     f"moving at {speed:.1f} m/s)")


#: The model's fields the loop changes as it goes (gains, the assist's caps, the root's damping,
#: the feet's grip); they are put back however the loop ends.
_CHANGED_FIELDS = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping", "geom_friction")


def _restoring_the_model(func: Callable[..., Result]) -> Callable[..., Result]:
    """Run ``func(character, ...)`` and put back the fields of ``character.model`` it changes,
    also when it raises (an instability, a thrown body): a character is reusable after a run."""

    @functools.wraps(func)
    def restoring(character: Character, *args: Any, **kwargs: Any) -> Result:
        model = character.model
        saved = {name: getattr(model, name).copy() for name in _CHANGED_FIELDS}
        try:
            return func(character, *args, **kwargs)
        finally:
            for name, value in saved.items():
                getattr(model, name)[:] = value

    return restoring


class _Fall:
    """A tracked fall (level 3): the pose the body had when it began, blended into the falling
    reference of its direction (eq. 5, M = M_s (1 - h) + M_r h, per hinge angle: the slerp of
    each one-axis rotation), and braced again for another direction the trunk tips toward."""

    def __init__(self, falls: dict[str, np.ndarray], direction: str, tick: int, pose: np.ndarray,
                 heading: tuple[np.ndarray, np.ndarray], rebrace_deg: float) -> None:
        self._falls = falls
        self.braced = [direction]  # the directions braced for, in order
        self._tick, self._target, self._from = tick, falls[direction], pose
        self._heading = heading  # forward and left at the fall's start
        self._rebrace_sin = math.sin(math.radians(rebrace_deg)) if rebrace_deg > 0 else math.inf

    def rebrace(self, trunk_up: np.ndarray, tick: int, pose: np.ndarray) -> str | None:
        """Brace for the direction the trunk's up axis ``trunk_up`` ``(3,)`` leans toward, once it
        leans far enough that way and that way is not braced for yet; returns it, or None."""
        tipping, lean = way(trunk_up, *self._heading)
        if lean < self._rebrace_sin or tipping in self.braced:
            return None
        self.braced.append(tipping)
        self._tick, self._target, self._from = tick, self._falls[tipping], pose.copy()
        return tipping

    def targets(self, tick: int, dt: float, blend_s: float) -> np.ndarray:
        """The hinge targets ``(D,)`` for ``tick``: smoothstep-blended over ``blend_s`` seconds."""
        since = tick - self._tick
        h = min(1.0, since * dt / max(blend_s, 1e-6))
        h = h * h * (3.0 - 2.0 * h)
        return self._from * (1.0 - h) + self._target[min(since, self._target.shape[0] - 1)] * h


def _react(active: dict[str, float], hit_now: set[str], torso_on: bool, qdot_ref: np.ndarray, qvel: np.ndarray, vadr: np.ndarray,
           segment_dofs: dict[str, np.ndarray], levels: Levels, t: float, peaks: dict[str, float]) -> bool:
    """Level 2 at time ``t``: update ``active`` (segment -> the time its deviation settled, -1
    while unsettled) from the segments ``hit_now`` and each active segment's joint-velocity
    deviation v_d = |v_r - v_f| (``qdot_ref`` ``(D,)``, ``qvel`` the state's); record each
    segment's largest v_d in ``peaks``. Returns whether the torso is tracked physically too (a
    v_d above the torso threshold, until every segment has settled)."""
    for name in hit_now:
        active[name] = -1.0
    for name in list(active):
        dofs = segment_dofs[name]
        v_d = float(np.linalg.norm(qdot_ref[dofs] - qvel[vadr[dofs]]))
        peaks[name] = max(peaks.get(name, 0.0), v_d)
        if v_d > levels.torso_threshold:
            torso_on = True
        if v_d > levels.settle_threshold or name in hit_now:
            active[name] = -1.0
        elif active[name] < 0:
            active[name] = t
        elif t - active[name] >= levels.settle_s:
            del active[name]
    return torso_on if active else False


def _play_back(model: mujoco.MjModel, data: mujoco.MjData, jac_com: np.ndarray, hip: int, q_adr: np.ndarray, v_adr: np.ndarray,
               q: np.ndarray, qdot: np.ndarray) -> None:
    """Set the level-1 upper body's joints (qpos addresses ``q_adr``, qvel ``v_adr``) to the
    reference's ``q`` and ``qdot``. Kinematic, but it must not push the body along: the root's
    velocity takes up the change of the centre of mass's velocity the playback makes. (Only the
    linear part: the orientation assist already steers the pelvis, and taking up the angular part
    too made the pelvis track worse on real walks.) ``jac_com`` ``(3, nv)``: scratch."""
    mujoco.mj_jacSubtreeCom(model, data, jac_com, hip)
    change = qdot - data.qvel[v_adr]
    data.qpos[q_adr] = q
    data.qvel[v_adr] = qdot
    data.qvel[ROOT_VEL] -= jac_com[:, v_adr] @ change


def _record_contacts(model: mujoco.MjModel, data: mujoco.MjData, result: Result, tick: int, t: float, ground: int,
                     geom_body: list[int], feet: tuple[int, int], neck: int, body_names: tuple[str, ...]) -> None:
    """The tick's ground contacts into ``result``: which bones touch the ground, the deepest
    penetration, each bone's first touch (at time ``t``) other than the feet, and the head's
    speed when it first lands. A plain loop: a tick has a handful of contacts, fewer than
    NumPy's per-call cost."""
    contact = data.contact
    on_ground = result.ground_contact[tick]
    for (a, b), dist in zip(contact.geom.tolist(), contact.dist.tolist()):
        if a != ground and b != ground:
            continue
        if -dist > result.max_penetration_m:
            result.max_penetration_m = -dist
        body = geom_body[b if a == ground else a]
        on_ground[body - 1] = True
        if body in feet:
            continue
        name = body_names[body - 1]
        if name not in result.first_contact:
            result.first_contact[name] = round(t, 6)
            if body == neck:
                velocity = np.zeros(6)
                mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
                result.head_impact_speed = float(np.linalg.norm(velocity[3:]))


@_quiet_mujoco
@_restoring_the_model
def simulate(
    character: Character,
    reference: Reference,
    *,
    nstep: int,
    segments: dict[str, tuple[str, ...]],
    pushes: Sequence[Push] = (),
    assist: Assist = Assist(),
    levels: Levels = Levels(),
    grip: Grip = Grip(),
    kp_scale: float = 1.0,
    kd_scale: float = 1.0,
    balance: Callable[..., str | None] | None = None,
    falls: dict[str, np.ndarray] | None = None,
    fall_style: str = "tracked",
    fall_blend_s: float = 0.3,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> Result:
    """Run the loop over the whole reference and record it."""
    model = character.model
    data = mujoco.MjData(model)
    kp = character.kp * kp_scale
    kd = character.kd * kd_scale
    ctrl_ref = reference.q + (kd / kp) * reference.qdot  # the velocity target folded into the setpoint
    upper_bones = ("hip_to_torso", "torso") + tuple(b for s in UPPER_SEGMENTS for b in segments[s])
    upper = character.dofs_of(upper_bones)
    segment_dofs = {name: character.dofs_of(bones) for name, bones in segments.items()}
    qadr, vadr = character.qpos_adr, character.dof_adr
    hip = character.body_id("hip")
    neck = character.body_id("neck")
    feet = (character.body_id("left_foot"), character.body_id("right_foot"))
    ground = model.geom("ground").id
    geom_body = model.geom_bodyid.tolist()
    root_assist = RootAssist(character, reference, assist, pushes)
    nhinge = len(kp)
    ticks = reference.ticks
    dt = reference.dt
    push_ticks = [(int(math.floor(p.start / dt + 0.5)), int(math.floor((p.start + p.duration) / dt + 0.5)), p) for p in pushes]
    yielding_at = root_assist.yielding_at

    # Start on the reference, at rest relative to it.
    data.qpos[ROOT_POS] = reference.root_pos[0]
    data.qpos[ROOT_QUAT] = reference.root_quat[0]
    data.qpos[qadr] = reference.q[0]
    data.qvel[ROOT_VEL] = reference.root_vel[0]
    data.qvel[vadr] = reference.qdot[0]
    mujoco.mj_forward(model, data)

    result = Result(qpos=np.zeros((ticks, model.nq)))
    result.level_per_tick = np.ones(ticks, dtype=int)
    result.ground_contact = np.zeros((ticks, model.nbody - 1), dtype=bool)
    highest_hip = float(reference.root_pos[:, 2].max())
    # The pushes' own impulses may speed the body up that much more (a user's blow is not a throw).
    fastest = float(np.linalg.norm(reference.root_vel, axis=1).max()) if ticks else 0.0
    fastest += sum(float(np.linalg.norm(p.force_world)) * p.duration for p in pushes) / character.total_mass_kg
    active: dict[str, float] = {}  # segment -> time its deviation settled (-1 while unsettled)
    torso_on = False
    level = 1
    fall: _Fall | None = None
    torso = character.body_id("torso")
    last_state: tuple[int, str | None, bool] | None = None
    following = upper
    play_q = play_v = np.zeros(0, dtype=int)
    play_ref_q = play_ref_v = np.zeros((ticks, 0))
    body_names = character.bones
    xfrc = data.xfrc_applied
    jac_com = np.zeros((3, model.nv))  # d(centre of mass)/d(qvel); its root-slide block is the identity
    bad_qacc = data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)]
    # Each foot's friction per tick, from its reference's speed (the floor's own is lower: a
    # contact takes the larger of the two geoms' friction).
    reference_feet = reference.body_pos[:, [f - 1 for f in feet], :2]
    foot_speed = np.zeros((ticks, len(feet)))
    foot_speed[1:] = np.linalg.norm(np.diff(reference_feet, axis=0), axis=-1) / dt
    foot_friction = grip.per_tick(foot_speed)
    foot_geoms = [int(np.flatnonzero(model.geom_bodyid == f)[0]) for f in feet]
    ground_friction = float(model.geom_friction[ground, 0])
    model.geom_friction[ground, 0] = min(ground_friction, grip.swing_friction)
    support = LegSupport(character, weight_fraction=assist.leg_support, balance=assist.leg_balance, friction=assist.leg_friction,
                         kp=root_assist.kp, kd=root_assist.kd)
    for tick in range(ticks):
        t = tick * dt
        model.geom_friction[foot_geoms, 0] = foot_friction[tick]
        data.qfrc_applied[:] = 0.0
        if level < 3 and support.active and tick > 0:
            # Stance: the reference's foot is planted (it grips) and the foot is on the ground.
            stance = [n for n in range(2) if foot_friction[tick, n] >= grip.friction - 1e-9 and result.ground_contact[tick - 1, feet[n] - 1]]
            support.apply(model, data, stance, foot_friction[tick], reference.root_pos[tick], reference.root_vel[tick], bool(yielding_at[tick]))
        xfrc[:] = 0.0
        hit_now = set()
        for begin, end, push in push_ticks:
            if begin <= tick < end:
                xfrc[character.body_id(push.body), :3] += push.force_world
                hit_now.add(push.segment)
        if level < 3:
            root_assist.yield_for(model, tick)
            if hit_now or active:
                torso_on = _react(active, hit_now, torso_on, reference.qdot[tick], data.qvel, vadr, segment_dofs, levels, t, result.peak_deviation)
            level = 2 if active else 1
            if balance is not None and falls is not None:
                direction = balance(model, data, reference, tick, dt)
                if direction is not None:
                    level = 3
                    result.fall = {"t": round(t, 6), "direction": direction, "reference": f"fall_{direction}", "rebraced": []}
                    fall = _Fall(falls, direction, tick, data.qpos[qadr].copy(), heading_frame(reference.root_quat[tick]), levels.rebrace_deg)
                    foot_friction[tick + 1 :] = grip.friction  # in a fall both feet grip
        state = (level, ",".join(sorted(active)) or None, torso_on)
        if state != last_state:  # gains and kinematic playback change only with the level state
            gain_kp, gain_kd = kp.copy(), kd.copy()
            if level < 3:
                compliant = set()
                for name in active:
                    compliant.update(segment_dofs[name].tolist())
                if torso_on:
                    compliant.update(segment_dofs["torso"].tolist())
                following = np.array([d for d in upper if d not in compliant], dtype=int)
                gain_kp[following] *= levels.upper_stiffness
                gain_kd[following] *= levels.upper_stiffness
                play_q, play_v = qadr[following], vadr[following]
                play_ref_q, play_ref_v = reference.q[:, following], reference.qdot[:, following]
            else:
                root_assist.release(model)  # balance is lost: the assist lets go
            if level == 3 and fall_style == "ragdoll":
                gain_kp[:] = 0.0
                gain_kd[:] = 0.02 * kd
            elif level == 3:  # a braced fall holds its protective pose firmly
                gain_kp *= levels.fall_stiffness
                gain_kd *= math.sqrt(levels.fall_stiffness)
            set_gains(model, gain_kp, gain_kd)
            if last_state is None or state[:3] != last_state[:3]:
                result.levels.append({"t": round(t, 6), "level": level, "segment": state[1], "torso": bool(torso_on)})
            last_state = state
        if level < 3:
            if len(following) and levels.playback:
                _play_back(model, data, jac_com, hip, play_q, play_v, play_ref_q[tick], play_ref_v[tick])
            data.ctrl[:nhinge] = ctrl_ref[tick]
            root_assist.drive(data, tick, firm_allowed=level == 1 and not hit_now)  # never firm against a push
        elif fall is not None:
            if fall_style == "tracked":
                tipping = fall.rebrace(data.xmat[torso].reshape(3, 3)[:, 2], tick, data.qpos[qadr])  # where the trunk's up axis leans
                if tipping is not None and result.fall is not None:
                    result.fall["rebraced"].append({"t": round(t, 6), "reference": f"fall_{tipping}"})
            data.ctrl[:nhinge] = fall.targets(tick, dt, fall_blend_s)
            if fall_style == "tracked" and result.fall is not None and tick % 5 == 0:
                # The fall is over: the body lets go and lies down instead of holding itself up
                # on its arms.
                late = t - result.fall["t"] - levels.fall_relax_after_s
                if late > 0:
                    scale = max(levels.fall_relax_to, 1.0 - late)
                    set_gains(model, gain_kp * scale, gain_kd * math.sqrt(scale))
        mujoco.mj_step(model, data, nstep=nstep)
        if bad_qacc.number:  # MuJoCo reset the state: say so instead of tracking garbage
            raise Unstable(f"track: the simulation went unstable at t={t:.3f} s (MuJoCo: NaN or huge accelerations, DOF {int(bad_qacc.lastinfo)})")
        if level < 3:
            root_assist.record(data, tick)
        _check_not_thrown(data, t + dt, highest_hip, fastest)
        result.qpos[tick] = data.qpos
        result.level_per_tick[tick] = level
        if data.ncon:
            _record_contacts(model, data, result, tick, t + dt, ground, geom_body, feet, neck, body_names)
        if tick % 100 == 0:
            progress(tick, ticks)
    progress(ticks, ticks)
    result.assist_force_n, result.assist_vertical_n = root_assist.force_n, root_assist.vertical_n
    result.assist_horizontal_n, result.assist_torque_nm = root_assist.horizontal_n, root_assist.torque_nm
    result.assist_impulse_ns = root_assist.impulse_ns
    return result
