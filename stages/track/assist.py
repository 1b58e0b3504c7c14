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
vertical and horizontal parts (N) and the torque (N m). Frames: MuJoCo's (+Z up).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from .body import ASSIST, ASSIST_HORIZONTAL, ROOT_QUAT, ROOT_SPIN, Character, set_assist
from .reference import Reference

if TYPE_CHECKING:
    from .simulate import Assist, Push

__all__ = ["RootAssist"]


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
        self._err = np.zeros(3)
        self._torque = np.zeros(3)
        self.forces_n = np.zeros((ticks, 3))  # (T, 3) the slides' forces x, y, z (N), recorded per tick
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
        ``firm_allowed``: level 1 and no push acting."""
        if not self.on:
            return
        reference, config = self.reference, self.config
        data.ctrl[ASSIST] = self._ctrl[tick]
        root_quat = data.qpos[ROOT_QUAT]
        mujoco.mju_subQuat(self._err, reference.root_quat[tick], root_quat)
        # Firm while the pelvis is where the reference has it; back to the base stiffness as it
        # falls behind (a stiff hold then fights the legs that must carry it on).
        if firm_allowed:
            x, y = data.qpos[:2].tolist()
            rx, ry, _ = reference.root_pos_rows[tick]
            firm = max(0.0, 1.0 - math.hypot(x - rx, y - ry) / config.orientation_relax_m)
        else:
            firm = 0.0
        self._err *= config.orientation_kp * (1.0 + (config.orientation_firm - 1.0) * firm)
        torque = self._torque
        mujoco.mju_rotVecQuat(torque, self._err, root_quat)
        tx, ty, tz = torque.tolist()
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        if norm > config.max_torque_nm:
            torque *= config.max_torque_nm / norm
        data.xfrc_applied[self._hip, 3:] = torque
        self.torque_nm[tick] = min(norm, config.max_torque_nm)

    def release(self, model: mujoco.MjModel) -> None:
        """Balance is lost: the assist lets go, and the root's damping is its own again."""
        set_assist(model, 0.0, 0.0, 0.0, 0.0)
        model.dof_damping[ROOT_SPIN] = self._root_damping

    def record(self, data: mujoco.MjData, tick: int) -> None:
        """After the tick's steps: the force the servos gave (N)."""
        if self.on:
            self.forces_n[tick] = data.actuator_force[ASSIST]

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
