"""The root assist: capped implicit servos on the root's slides, and a torque on the pelvis.

The servos pull the pelvis toward the reference root (stiffness and damping from
``Assist.frequency_hz`` and ``damping_ratio`` on the body's mass); MuJoCo integrates them
implicitly and caps them per axis (``actuator_forcerange``): the vertical at
``max_force_fraction`` of body weight, the horizontal at ``horizontal_fraction``. The orientation
part is an explicit torque on the pelvis, its damping the ball joint's (implicit) damping; it is
firm (``orientation_firm`` times ``orientation_kp``) at level 1 while the pelvis is on its
reference and never against a push. The horizontal pull lets go while a push on the trunk acts
and for ``yield_s`` after it. At level 3 the whole assist lets go.

Everything the assist gives is recorded per control tick, for the report: the force, its
vertical and horizontal parts (N) and the torque (N m). The force is the one the body gets
(:func:`given_force`): MuJoCo integrates the servos implicitly, so what a physics step applies is
the servos' force at the state the step ends in, not the force at its start that MuJoCo reports
(``actuator_force``); the recorded force is the mean over the tick's physics steps. Frames:
MuJoCo's (+Z up).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numba import njit

from .body import ASSIST_HORIZONTAL, ROOT_SPIN, Character, set_assist
from .reference import Reference

if TYPE_CHECKING:
    from .simulate import Assist, Push

__all__ = ["RootAssist", "given_force", "orientation_error"]


@njit(cache=True, nogil=True)
def orientation_error(want: np.ndarray, have: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out`` ``(3,)``: the rotation vector (rad, in the frame of ``have``) that turns the unit
    quaternion ``have`` into ``want`` (w, x, y, z): the axis and angle of ``conj(have) want``,
    the angle within a half turn either way."""
    aw, ax, ay, az = have[0], -have[1], -have[2], -have[3]
    bw, bx, by, bz = want[0], want[1], want[2], want[3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    sine = math.sqrt(x * x + y * y + z * z)
    if sine < 1e-15:
        out[0] = out[1] = out[2] = 0.0
        return
    angle = 2.0 * math.atan2(sine, w)
    if angle > math.pi:
        angle -= 2.0 * math.pi
    scale = angle / sine
    out[0], out[1], out[2] = x * scale, y * scale, z * scale


@njit(cache=True, nogil=True)
def _drive(targets: np.ndarray, root_quat: np.ndarray, root_pos: np.ndarray, tick: int, gains: np.ndarray, firm_allowed: bool, hip: int,
           qpos: np.ndarray, ctrl: np.ndarray, xfrc: np.ndarray, torque_nm: np.ndarray) -> None:  # pragma: no cover - compiled
    """The slides' targets (the last three of ``ctrl``) from ``targets`` ``(T, 3)``, and the pelvis
    torque on body ``hip`` of ``xfrc`` ``(nbody, 6)`` toward ``root_quat`` ``(T, 4)``, its length
    recorded in ``torque_nm`` ``(T,)``. ``gains`` ``(4,)``: the orientation stiffness (N m/rad),
    its firm multiple, the drift (m) from ``root_pos`` ``(T, 3)`` at which it is back to the
    base, and the torque's cap (N m)."""
    n = ctrl.shape[0]
    for i in range(3):
        ctrl[n - 3 + i] = targets[tick, i]
    err = np.empty(3)
    orientation_error(root_quat[tick], qpos[3:7], err)
    firm = 0.0
    if firm_allowed:
        firm = max(0.0, 1.0 - math.hypot(qpos[0] - root_pos[tick, 0], qpos[1] - root_pos[tick, 1]) / gains[2])
    scale = gains[0] * (1.0 + (gains[1] - 1.0) * firm)
    ex, ey, ez = err[0] * scale, err[1] * scale, err[2] * scale
    w, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    # v + 2 w (u x v) + 2 u x (u x v), u the quaternion's vector part: the error turned into the world
    cx, cy, cz = qy * ez - qz * ey, qz * ex - qx * ez, qx * ey - qy * ex
    tx = ex + 2.0 * (w * cx + qy * cz - qz * cy)
    ty = ey + 2.0 * (w * cy + qz * cx - qx * cz)
    tz = ez + 2.0 * (w * cz + qx * cy - qy * cx)
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if norm > gains[3]:
        shrink = gains[3] / norm
        tx, ty, tz, norm = tx * shrink, ty * shrink, tz * shrink, gains[3]
    xfrc[hip, 3], xfrc[hip, 4], xfrc[hip, 5] = tx, ty, tz
    torque_nm[tick] = norm


@njit(cache=True, nogil=True)
def given_force(gainprm: np.ndarray, biasprm: np.ndarray, forcerange: np.ndarray, ctrl: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                total: np.ndarray) -> None:  # pragma: no cover - compiled
    """Add to ``total`` ``(3,)`` the force (N, x y z) the assist's servos (the last three
    actuators, on the root's slides ``qpos[0:3]``) gave over the physics step that ended in this
    state: MuJoCo's position-servo force ``gain ctrl + bias0 + bias1 q + bias2 qdot``, capped at
    the actuator's ``forcerange``, evaluated at the step's end. With the servos' stiffness and
    damping integrated implicitly, that is what the step applied (a capped servo, whose force
    does not depend on the state, gives its cap either way). On a real walk the force at the
    step's start (MuJoCo's ``actuator_force``) overstates what the body gets: on the CMU 02_01
    walk a mean forward pull of 0.116 of the body weight against 0.028 by this measure, which is
    the one the contacts' forces and the body's momentum balance with."""
    n = ctrl.shape[0]
    for i in range(3):
        a = n - 3 + i
        force = gainprm[a, 0] * ctrl[a] + biasprm[a, 0] + biasprm[a, 1] * qpos[i] + biasprm[a, 2] * qvel[i]
        total[i] += min(forcerange[a, 1], max(forcerange[a, 0], force))


class RootAssist:
    """The assist of one run: set up on the model, driven each control tick, released at a fall."""

    def __init__(self, character: Character, reference: Reference, config: Assist, pushes: Sequence[Push]) -> None:
        model = character.model
        self.character, self.reference, self.config = character, reference, config
        weight = character.total_mass_kg * 9.81
        omega = 2.0 * math.pi * config.frequency_hz
        self.kp = character.total_mass_kg * omega * omega
        self.kd = 2.0 * config.damping_ratio * character.total_mass_kg * omega
        self.max_force = config.max_force_fraction * weight
        self.on = self.max_force > 0
        self.horizontal_cap = config.horizontal_fraction * weight if self.on else 0.0
        set_assist(model, self.kp, self.kd, self.horizontal_cap, self.max_force)
        self._root_damping = model.dof_damping[ROOT_SPIN].copy()
        if self.on:
            model.dof_damping[ROOT_SPIN] = config.orientation_kd
        self._hip = character.body_id("hip")
        dt, ticks = reference.dt, reference.ticks
        self._ctrl = reference.root_pos + (self.kd / self.kp) * reference.root_vel if self.kp > 0 else reference.root_pos
        # It does not take a push on the trunk: holding the pelvis to a reference that walks on
        # cancelled half of a strong push, and pulled a stopped body back into its walk. A pull on
        # a limb is the limb's (level 2): the body stays assisted.
        self.yielding_at = np.zeros(ticks, dtype=bool)
        after = int(math.floor(config.yield_s / dt + 0.5))
        for push in pushes:
            if push.segment == "torso":
                begin, end = int(math.floor(push.start / dt + 0.5)), int(math.floor((push.start + push.duration) / dt + 0.5))
                self.yielding_at[begin : end + after] = True
        self._yielding = False
        self._gains = np.array([config.orientation_kp, config.orientation_firm, config.orientation_relax_m, config.max_torque_nm])
        self.forces_n = np.zeros((ticks, 3))  # (T, 3) the slides' forces x, y, z (N), recorded per tick by the loop
        self.torque_nm = np.zeros(ticks)

    def yield_for(self, model: mujoco.MjModel, tick: int) -> None:
        """Let the horizontal pull go while a push on the trunk is taken, and take hold again after."""
        if not self.on:
            return
        yielding = bool(self.yielding_at[tick])
        if yielding != self._yielding:
            cap = 0.0 if yielding else self.horizontal_cap
            model.actuator_forcerange[ASSIST_HORIZONTAL] = (-cap, cap)
            self._yielding = yielding

    def drive(self, data: mujoco.MjData, tick: int, *, firm_allowed: bool) -> None:
        """Set the slides' targets and the pelvis torque for ``tick`` (levels 1 and 2);
        ``firm_allowed``: level 1 and no push acting. The torque is firm while the pelvis is
        where the reference has it, and back to the base stiffness as it falls behind (a stiff
        hold then fights the legs that must carry it on)."""
        if self.on:
            _drive(self._ctrl, self.reference.root_quat, self.reference.root_pos, tick, self._gains, firm_allowed, self._hip, data.qpos, data.ctrl,
                   data.xfrc_applied, self.torque_nm)

    def release(self, model: mujoco.MjModel) -> None:
        """Balance is lost: the assist lets go, and the root's damping is its own again."""
        set_assist(model, 0.0, 0.0, 0.0, 0.0)
        model.dof_damping[ROOT_SPIN] = self._root_damping

    @property
    def force_n(self) -> np.ndarray:
        """``(T,)`` the force's length per tick (N)."""
        return np.asarray(np.linalg.norm(self.forces_n, axis=1))

    @property
    def vertical_n(self) -> np.ndarray:
        """``(T,)`` its vertical part, up positive (N)."""
        return self.forces_n[:, 2].copy()

    @property
    def horizontal_n(self) -> np.ndarray:
        """``(T,)`` the length of its horizontal part (N)."""
        return np.asarray(np.linalg.norm(self.forces_n[:, :2], axis=1))

    @property
    def impulse_ns(self) -> float:
        """The impulse it gave over the run (N s)."""
        return float(self.force_n.sum()) * self.reference.dt
