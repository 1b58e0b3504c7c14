"""Support from the feet: the stance legs carry the body by their own joint torques.

Each control tick at levels 1 and 2, the support wanted of the floor is the body's weight times
``weight_fraction`` plus ``balance`` times the root assist's pull toward the reference root (the
same PD: the assist's stiffness and damping on the pelvis's position and velocity error). The
floor can only push up, and sideways within friction, so the wanted force is cut to an upward
one whose horizontal part is at most ``friction`` times its vertical. It is shared among the
stance feet (the reference's foot is planted and the foot is on the ground), more to the foot
nearer the centre of mass, and each leg gives its share by joint torques ``tau = -J^T f``: the
leg pushes the floor down by ``f`` at the foot, and the floor pushes the body up by the same
(``J``: the foot's translational Jacobian over that leg's hinges). These are internal torques:
what reaches the body does so through its contacts, and what the feet cannot give is left to the
capped root assist.

While a push on the trunk is being taken (the assist's horizontal pull yields), the legs give no
horizontal pull either: the body gives to the push.

Frames: MuJoCo's (+Z up). Shapes: ``foot_friction`` ``(2,)`` per foot, left then right.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .body import ROOT_POS, ROOT_VEL, Character, as_index

__all__ = ["LegSupport"]

LEGS = (("left_upper_leg", "left_lower_leg", "left_foot"), ("right_upper_leg", "right_lower_leg", "right_foot"))


@dataclass
class LegSupport:
    """Applies the stance legs' support torques to ``data.qfrc_applied`` once per control tick.

    Per tick the arithmetic is on Python floats: a handful of three-vectors, for which NumPy's
    per-call cost is larger than the work."""

    character: Character
    weight_fraction: float
    balance: float
    friction: float
    kp: float  # the root assist's stiffness (N/m) and damping (N s/m)
    kd: float
    _legs: list[np.ndarray | slice] = field(init=False)
    _feet: tuple[int, int] = field(init=False)
    _force: np.ndarray = field(init=False)
    _no_torque: np.ndarray = field(init=False)
    _through: np.ndarray = field(init=False)  # (nv,) J^T f of the feet's forces

    def __post_init__(self) -> None:
        c = self.character
        self._legs = [as_index(c.dof_adr[c.dofs_of(bones)]) for bones in LEGS]
        self._feet = (c.body_id("left_foot"), c.body_id("right_foot"))
        self._force, self._no_torque = np.zeros(3), np.zeros(3)
        self._through = np.zeros(c.model.nv)

    @property
    def active(self) -> bool:
        return self.weight_fraction > 0 or self.balance > 0

    def wanted(self, data: mujoco.MjData, root_pos: Sequence[float], root_vel: Sequence[float], yielding: bool) -> tuple[float, float, float]:
        """The force (x, y, z) wanted of the floor this tick (N), upward and within friction;
        ``root_pos`` and ``root_vel``: the reference root's (3 each)."""
        fx = fy = 0.0
        fz = self.weight_fraction * self.character.total_mass_kg * 9.81
        if self.balance > 0 and not yielding:
            x, y, z = data.qpos[ROOT_POS].tolist()
            vx, vy, vz = data.qvel[ROOT_VEL].tolist()
            kp, kd, b = self.kp, self.kd, self.balance
            fx = b * (kp * (float(root_pos[0]) - x) + kd * (float(root_vel[0]) - vx))
            fy = b * (kp * (float(root_pos[1]) - y) + kd * (float(root_vel[1]) - vy))
            fz += b * (kp * (float(root_pos[2]) - z) + kd * (float(root_vel[2]) - vz))
        fz = max(0.0, fz)
        side = math.hypot(fx, fy)
        if side > self.friction * fz:
            scale = self.friction * fz / side
            fx, fy = fx * scale, fy * scale
        return fx, fy, fz

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData, stance: list[int], foot_friction: Sequence[float],
              root_pos: Sequence[float], root_vel: Sequence[float], yielding: bool) -> None:
        """Add the stance legs' torques to ``data.qfrc_applied`` (``stance``: feet 0 and/or 1)."""
        if not stance:
            return
        fx, fy, fz = self.wanted(data, root_pos, root_vel, yielding)
        xpos, feet = data.xpos, self._feet
        if len(stance) == 1:
            parts: list[tuple[int, float]] = [(stance[0], 1.0)]
        else:  # more to the foot nearer the centre of mass
            com_x, com_y = data.subtree_com[1, :2].tolist()
            shares = []
            for n in stance:
                foot_x, foot_y = xpos[feet[n], :2].tolist()
                shares.append(1.0 / (math.hypot(com_x - foot_x, com_y - foot_y) + 0.05))
            total = sum(shares)
            parts = [(n, share / total) for n, share in zip(stance, shares)]
        force, through, qfrc = self._force, self._through, data.qfrc_applied
        through[:] = 0.0
        for n, part in parts:
            sx, sy, sz = fx * part, fy * part, fz * part
            side = math.hypot(sx, sy)
            grip = self.friction * float(foot_friction[n]) * sz
            if side > grip:  # a foot that slides cannot push sideways
                sx, sy = sx * grip / side, sy * grip / side
            force[0], force[1], force[2] = sx, sy, sz
            foot = feet[n]
            mujoco.mj_applyFT(model, data, force, self._no_torque, xpos[foot], foot, through)  # J^T f, from the foot to the root
            legs = self._legs[n]  # this foot's force reaches only the root and its own leg
            qfrc[legs] -= through[legs]
