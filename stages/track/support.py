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
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .body import ROOT_POS, ROOT_VEL, Character

__all__ = ["LegSupport"]

LEGS = (("left_upper_leg", "left_lower_leg", "left_foot"), ("right_upper_leg", "right_lower_leg", "right_foot"))


@dataclass
class LegSupport:
    """Applies the stance legs' support torques to ``data.qfrc_applied`` once per control tick."""

    character: Character
    weight_fraction: float
    balance: float
    friction: float
    kp: float  # the root assist's stiffness (N/m) and damping (N s/m)
    kd: float
    _legs: list[np.ndarray] = field(init=False)
    _feet: tuple[int, int] = field(init=False)
    _jac: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        c = self.character
        self._legs = [c.dof_adr[c.dofs_of(bones)] for bones in LEGS]
        self._feet = (c.body_id("left_foot"), c.body_id("right_foot"))
        self._jac = np.zeros((3, c.model.nv))

    @property
    def active(self) -> bool:
        return self.weight_fraction > 0 or self.balance > 0

    def wanted(self, data: mujoco.MjData, root_pos: np.ndarray, root_vel: np.ndarray, yielding: bool) -> np.ndarray:
        """The force ``(3,)`` wanted of the floor this tick (N), upward and within friction."""
        want = np.array([0.0, 0.0, self.weight_fraction * self.character.total_mass_kg * 9.81])
        if self.balance > 0 and not yielding:
            want += self.balance * (self.kp * (root_pos - data.qpos[ROOT_POS]) + self.kd * (root_vel - data.qvel[ROOT_VEL]))
        want[2] = max(0.0, float(want[2]))
        side = math.hypot(float(want[0]), float(want[1]))
        if side > self.friction * want[2]:
            want[:2] *= self.friction * want[2] / side
        return want

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData, stance: list[int], foot_friction: np.ndarray,
              root_pos: np.ndarray, root_vel: np.ndarray, yielding: bool) -> None:
        """Add the stance legs' torques to ``data.qfrc_applied`` (``stance``: feet 0 and/or 1)."""
        if not stance:
            return
        want = self.wanted(data, root_pos, root_vel, yielding)
        com = data.subtree_com[1]
        shares = [1.0 / (math.hypot(float(com[0] - data.xpos[self._feet[n], 0]), float(com[1] - data.xpos[self._feet[n], 1])) + 0.05) for n in stance]
        total = sum(shares)
        for n, share in zip(stance, shares):
            force = want * (share / total)
            side = math.hypot(float(force[0]), float(force[1]))
            grip = self.friction * float(foot_friction[n]) * float(force[2])
            if side > grip:  # a foot that slides cannot push sideways
                force[:2] *= grip / side
            mujoco.mj_jacBody(model, data, self._jac, None, self._feet[n])
            legs = self._legs[n]
            data.qfrc_applied[legs] -= self._jac[:, legs].T @ force
