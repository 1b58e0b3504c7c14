"""The simulation loop of the three-level tracking method.

Per control tick (``k`` physics steps of ``mj_step(..., nstep=k)``), in this order:

- contacts (:mod:`.contacts`): each foot's grip for the tick; the legs' support (:mod:`.support`)
  from the feet on the ground within 0.1 s of their reference's planted ticks, and the stance
  feet (planted in the reference and on the ground) for the setpoints below;
- pushes: the perturbations acting now, as forces on their bodies;
- levels (:mod:`.levels`): level 2 takes a hit segment physically while its joint velocities
  deviate from the reference's, the torso too above a threshold; balance loss (:mod:`.balance`)
  starts level 3;
- gains: set only when the level state changes (the level-1 upper body stiffer, a fall's softer);
- drive: at levels 1 and 2 the upper body that follows the reference is played back
  (:mod:`.playback`), the servos get the reference's setpoints ``ctrl = q_d + (kd / kp) qdot_d``,
  the stance legs' changed to hold the pelvis on its reference (:mod:`.stance_legs`), and the root
  assist (:mod:`.assist`) its targets; at level 3 the servos track the falling
  reference (:mod:`.falls`), or, with ``fall_style = "ragdoll"``, go limp;
- step, then the records: the state, the level, the assist's force, the ground contacts; a blow-up
  or a thrown body raises.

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
from numba import njit

from mocap.pipeline.errors import StageError

from . import sole_fit
from .assist import RootAssist, given_force
from .balance import heading_frame
from .body import ROOT_POS, ROOT_QUAT, ROOT_VEL, SERVOS, Character, set_gains
from .contacts import ContactLog, FootGrip, Grip
from .falls import TrackedFall, fall_gains, relaxed
from .levels import Levels, LevelState
from .playback import Playback
from .reference import Reference
from .reference_balance import balance_demand
from .stance_legs import StanceLegs
from .support import FootJacobians, LegSupport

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
    leg_friction: float = 0.4  # the legs' horizontal push at most this times their vertical one
    leg_feed_forward: float = 0.0  # share of the mass times the reference centre of mass's acceleration the stance legs ask of the floor
    sole_torque: float = 0.3  # share of the soles' tipping limits the legs' moment-cancelling torque may use (.support)
    stance_ik: float = 0.0  # share of the change of the stance legs' setpoints that puts the pelvis on its reference (.stance_legs)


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
    assist_xyz_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (T, 3) the force itself (MuJoCo's frame)
    assist_vertical_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) its vertical part (up positive)
    assist_horizontal_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) the length of its horizontal part
    assist_torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) the length of its orientation torque
    soles: dict[str, dict[str, object]] = field(default_factory=dict)  # foot -> how its box was fitted (.sole_fit)
    reference_balance: dict[str, float] = field(default_factory=dict)  # what the reference asks of the soles (.reference_balance)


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


@njit(cache=True, nogil=True)
def _record(qpos: np.ndarray, qvel: np.ndarray, given: np.ndarray, steps: int, tick: int, level: int, states: np.ndarray, levels: np.ndarray,
            assist_forces: np.ndarray, highest_hip: float, fastest: float, thrown: np.ndarray) -> bool:  # pragma: no cover - compiled
    """After a tick's steps: its state into ``states`` ``(T, nq)``, its level into ``levels``
    ``(T,)``, and below level 3 the assist's force into ``assist_forces`` ``(T, 3)``: the
    ``steps`` physics steps' sum ``given`` (:func:`.assist.given_force`), averaged, and
    ``given`` zeroed for the next tick. Returns whether the body was thrown: the pelvis more than
    :data:`THROWN_RISE_M` above the reference's highest hip or more than
    :data:`THROWN_EXTRA_SPEED_M_S` faster than ``fastest``; ``thrown`` ``(2,)`` gets the rise
    and the speed (MuJoCo's frame: +Z up)."""
    for i in range(qpos.shape[0]):
        states[tick, i] = qpos[i]
    levels[tick] = level
    for i in range(3):
        if level < 3:
            assist_forces[tick, i] = given[i] / steps
        given[i] = 0.0
    rise = qpos[2] - highest_hip
    speed = math.sqrt(qvel[0] * qvel[0] + qvel[1] * qvel[1] + qvel[2] * qvel[2])
    thrown[0], thrown[1] = rise, speed
    return rise > THROWN_RISE_M or speed > fastest + THROWN_EXTRA_SPEED_M_S


#: The model's fields the loop changes as it goes (gains, the assist's caps, the root's damping,
#: the feet's grip); they are put back however the loop ends.
_CHANGED_FIELDS = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping", "geom_friction", "geom_pos")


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


def _pushes_by_tick(pushes: Sequence[Push], dt: float) -> list[tuple[int, int, Push]]:
    """Each push's first tick and the tick after its last."""
    return [(int(math.floor(p.start / dt + 0.5)), int(math.floor((p.start + p.duration) / dt + 0.5)), p) for p in pushes]


class _Run:
    """One run of the loop: the character, its reference, and the parts that drive it."""

    def __init__(self, character: Character, reference: Reference, *, nstep: int, segments: dict[str, tuple[str, ...]],
                 pushes: Sequence[Push], assist: Assist, levels: Levels, grip: Grip, kp_scale: float, kd_scale: float,
                 balance: Callable[..., str | None] | None, falls: dict[str, np.ndarray] | None, fall_style: str, fall_blend_s: float,
                 soles: bool) -> None:
        self.character, self.reference = character, reference
        self.model = model = character.model
        self.data = mujoco.MjData(model)
        self._qfrc, self._xfrc = self.data.qfrc_applied, self.data.xfrc_applied  # views, taken once (each access makes a new one)
        # What the assist's force is worked out from after each physics step (.assist.given_force),
        # the model's fields written in place when the assist changes: views, taken once too.
        self._assist_views = (model.actuator_gainprm, model.actuator_biasprm, model.actuator_forcerange, self.data.ctrl, self.data.qpos, self.data.qvel)
        self._given = np.zeros(3)  # the assist's force summed over the tick's steps
        self.nstep, self.levels, self.balance, self.falls = nstep, levels, balance, falls
        self.fall_style, self.fall_blend_s = fall_style, fall_blend_s
        self.kp, self.kd = character.kp * kp_scale, character.kd * kd_scale
        self.ctrl_ref = reference.q + (self.kd / self.kp) * reference.qdot  # the velocity target folded into the setpoint
        upper_bones = ("hip_to_torso", "torso") + tuple(b for s in UPPER_SEGMENTS for b in segments[s])
        self.state = LevelState(levels, character.dofs_of(upper_bones), {name: character.dofs_of(bones) for name, bones in segments.items()})
        self.assist = RootAssist(character, reference, assist, pushes)
        self.pushes = [(begin, end, character.body_id(p.body), p) for begin, end, p in _pushes_by_tick(pushes, reference.dt)]
        self.grip = FootGrip(character, reference, grip)
        self.soles = sole_fit.fit_soles(character, reference, self.grip.planted) if soles else None
        if self.soles is not None:
            self.soles.apply(character)  # before the parts that read the soles' geometry
        jacobians = FootJacobians(character)  # the feet's, shared by the support and the stance legs
        self.support = LegSupport(character, weight_fraction=assist.leg_support, balance=assist.leg_balance, friction=assist.leg_friction,
                                  kp=self.assist.kp, kd=self.assist.kd, feed_forward=assist.leg_feed_forward,
                                  sole_torque=assist.sole_torque, jacobians=jacobians)
        self.stance_legs = StanceLegs(character, reference, gain=assist.stance_ik, jacobians=jacobians)
        self.stance: list[int] = []
        self.playback = Playback(character, reference)
        self.contacts = ContactLog(character, reference.ticks)
        self.torso = character.body_id("torso")
        self.fall: TrackedFall | None = None
        self.fall_record: dict[str, Any] | None = None
        self.gains = (self.kp, self.kd)  # the gains the level state set
        self.result = Result(qpos=np.zeros((reference.ticks, model.nq)))
        self.result.level_per_tick = np.ones(reference.ticks, dtype=int)
        self.result.ground_contact = self.contacts.ground_contact
        self.result.soles = self.soles.report() if self.soles is not None else {}
        self.result.reference_balance = balance_demand(character, reference)  # on the soles as the run has them
        self.highest_hip = float(reference.root_pos[:, 2].max())
        # The pushes' own impulses may speed the body up that much more (a user's blow is not a throw).
        fastest = float(np.linalg.norm(reference.root_vel, axis=1).max()) if reference.ticks else 0.0
        self.fastest = fastest + sum(float(np.linalg.norm(p.force_world)) * p.duration for p in pushes) / character.total_mass_kg
        self._bad_qacc = self.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)]
        self._thrown = np.zeros(2)  # the rise and speed _record measured

    def start(self) -> None:
        """On the reference's first frame, at rest relative to it, and lifted out of the floor if
        a body starts in it (the fitted soles of a foot not at its planted tilt, a reference
        whose first pose dips a toe): the contact would throw it up at the first step."""
        c, r, model, data = self.character, self.reference, self.model, self.data
        data.qpos[ROOT_POS] = r.root_pos[0]
        data.qpos[ROOT_QUAT] = r.root_quat[0]
        data.qpos[c.qpos_adr] = r.q[0]
        data.qvel[ROOT_VEL] = r.root_vel[0]
        data.qvel[c.dof_adr] = r.qdot[0]
        mujoco.mj_forward(model, data)
        ground = model.geom("ground").id
        depth = max((-float(data.contact.dist[i]) for i in range(data.ncon) if ground in data.contact.geom[i]), default=0.0)
        if depth > 0.0:
            data.qpos[2] += depth
            mujoco.mj_forward(model, data)

    def tick(self, tick: int) -> None:
        t = tick * self.reference.dt
        self._support(tick)
        hit_now = self._push(tick)
        if self.state.level < 3:
            self._take(tick, t, hit_now)
        self._set_gains(t)
        if self.state.level < 3:
            self._drive(tick, hit_now)
        else:
            self._fall(tick, t)
        self._step(tick, t)

    def _support(self, tick: int) -> None:
        """The feet's grip, and the stance legs' support."""
        model, data = self.model, self.data
        self.grip.set_on(model, tick)
        self._qfrc.fill(0.0)
        self.stance = []
        if self.state.level < 3 and (self.support.active or self.stance_legs.active) and tick > 0:
            on_ground = self.contacts.ground_contact[tick - 1]
            self.stance = self.grip.stance(tick, on_ground)
            if self.support.active:
                self.support.apply(model, data, self.grip.supporting(tick, on_ground), self.grip.friction[tick], self.reference, tick, bool(self.assist.yielding_at[tick]))

    def _push(self, tick: int) -> set[str]:
        """The pushes acting at ``tick`` on their bodies; returns the segments they hit."""
        xfrc = self._xfrc
        xfrc.fill(0.0)
        hit_now = set()
        for begin, end, body, push in self.pushes:
            if begin <= tick < end:
                xfrc[body, :3] += push.force_world
                hit_now.add(push.segment)
        return hit_now

    def _take(self, tick: int, t: float, hit_now: set[str]) -> None:
        """Levels 1 and 2, and the start of a fall when balance is lost."""
        c, r, state = self.character, self.reference, self.state
        self.assist.yield_for(self.model, tick)
        state.react(hit_now, r.qdot[tick], self.data.qvel, c.dof_adr, t, self.result.peak_deviation)
        if self.balance is None or self.falls is None:
            return
        direction = self.balance(self.model, self.data, r, tick, r.dt)
        if direction is None:
            return
        state.level = 3
        self.fall_record = self.result.fall = {"t": round(t, 6), "direction": direction, "reference": f"fall_{direction}", "rebraced": []}
        self.fall = TrackedFall(self.falls, direction, tick, self.data.qpos[c.qpos_adr].copy(), heading_frame(r.root_quat[tick]), self.levels.rebrace_deg)
        self.grip.grip_from(tick + 1)  # in a fall both feet grip

    def _set_gains(self, t: float) -> None:
        """The servos' gains and the playback's DOFs, when the level state changed."""
        state = self.state
        changed = state.changed()
        if changed is None:
            return
        if state.level < 3:
            gain_kp, gain_kd = state.upper_gains(self.kp, self.kd)
            self.playback.follow(state.following)
        else:
            self.assist.release(self.model)  # balance is lost: the assist lets go
            gain_kp, gain_kd = fall_gains(self.kp, self.kd, self.fall_style, self.levels)
        set_gains(self.model, gain_kp, gain_kd)
        self.gains = (gain_kp, gain_kd)
        self.result.levels.append({"t": round(t, 6), "level": changed[0], "segment": changed[1], "torso": bool(changed[2])})

    def _drive(self, tick: int, hit_now: set[str]) -> None:
        """Levels 1 and 2: playback, the servos' setpoints, the assist's targets."""
        if len(self.state.following) and self.levels.playback:
            self.playback.apply(self.model, self.data, tick)
        if self.stance_legs.active:
            self.stance_legs.adjust(self.model, self.data, tick, self.stance, bool(self.assist.yielding_at[tick]), self.ctrl_ref, self.data.ctrl)
        else:
            self.data.ctrl[SERVOS] = self.ctrl_ref[tick]
        self.assist.drive(self.data, tick, firm_allowed=self.state.level == 1 and not hit_now)  # never firm against a push

    def _fall(self, tick: int, t: float) -> None:
        """Level 3: the falling reference's targets, bracing again, relaxing late in the fall."""
        fall, record, data = self.fall, self.fall_record, self.data
        if fall is None:
            return
        tracked = self.fall_style == "tracked"
        if tracked:
            tipping = fall.rebrace(data.xmat[self.torso].reshape(3, 3)[:, 2], tick, data.qpos[self.character.qpos_adr])  # where the trunk's up axis leans
            if tipping is not None and record is not None:
                record["rebraced"].append({"t": round(t, 6), "reference": f"fall_{tipping}"})
        data.ctrl[SERVOS] = fall.targets(tick, self.reference.dt, self.fall_blend_s)
        if tracked and record is not None and tick % 5 == 0:
            # The fall is over: the body lets go and lies down instead of holding itself up on its arms.
            scale = relaxed(t - record["t"], self.levels)
            if scale is not None:
                set_gains(self.model, self.gains[0] * scale, self.gains[1] * math.sqrt(scale))

    def _step(self, tick: int, t: float) -> None:
        """The physics steps of the tick, and its records."""
        model, data = self.model, self.data
        given, gain, bias, limits, ctrl, qpos, qvel = self._given, *self._assist_views
        for _ in range(self.nstep):  # one at a time: the assist's force is taken at each step's end
            mujoco.mj_step(model, data)
            given_force(gain, bias, limits, ctrl, qpos, qvel, given)
        if self._bad_qacc.number:  # MuJoCo reset the state: say so instead of tracking garbage
            raise Unstable(f"track: the simulation went unstable at t={t:.3f} s (MuJoCo: NaN or huge accelerations, DOF {int(self._bad_qacc.lastinfo)})")
        result, thrown = self.result, self._thrown
        if _record(qpos, qvel, given, self.nstep, tick, self.state.level, result.qpos, result.level_per_tick, self.assist.forces_n,
                   self.highest_hip, self.fastest, thrown):
            raise Thrown(f"track: the body was thrown at {t + self.reference.dt:.2f} s (hip {max(float(thrown[0]), 0.0):.2f} m above the "
                         f"reference's highest, moving at {float(thrown[1]):.1f} m/s)")
        if data.ncon:
            self.contacts.record(model, data, tick, t + self.reference.dt)

    def finish(self) -> Result:
        result, assist, contacts = self.result, self.assist, self.contacts
        result.assist_force_n, result.assist_vertical_n, result.assist_xyz_n = assist.force_n, assist.vertical_n, assist.forces_n
        result.assist_horizontal_n, result.assist_torque_nm = assist.horizontal_n, assist.torque_nm
        result.assist_impulse_ns = assist.impulse_ns
        result.first_contact, result.head_impact_speed = contacts.first_contact, contacts.head_impact_speed
        result.max_penetration_m = contacts.max_penetration_m
        return result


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
    fit_soles: bool = False,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> Result:
    """Run the loop over the whole reference and record it; ``fit_soles``: the feet's boxes laid
    flat where the reference's feet stand (:mod:`.sole_fit`) for the run."""
    run = _Run(character, reference, nstep=nstep, segments=segments, pushes=pushes, assist=assist, levels=levels, grip=grip,
               kp_scale=kp_scale, kd_scale=kd_scale, balance=balance, falls=falls, fall_style=fall_style, fall_blend_s=fall_blend_s,
               soles=fit_soles)
    run.start()
    ticks = reference.ticks
    for tick in range(ticks):
        run.tick(tick)
        if tick % 100 == 0:
            progress(tick, ticks)
    progress(ticks, ticks)
    return run.finish()
