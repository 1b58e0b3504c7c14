"""Support from the feet: the stance legs carry the body by their own joint torques.

Each control tick at levels 1 and 2, the support wanted of the floor is the body's weight times
``weight_fraction``, plus ``feed_forward`` times the body's mass times the reference's centre-of-
mass acceleration (the force the floor gives a body that moves as the reference does: a walker's
braking and push-off, a jump's take-off), plus ``balance`` times the root assist's pull toward the
reference root (the same PD: the assist's stiffness and damping on the pelvis's position and
velocity error). The floor can only push up, and sideways within friction, so the wanted force is
cut to an upward one whose horizontal part is at most ``friction`` times its vertical. It is
shared among the stance feet (the reference's foot is planted and the foot is on the ground),
more to the foot nearer the centre of mass, and each leg gives its share by joint torques
``tau = -J^T w``: the leg pushes the floor by the wrench ``w`` at the foot, and the floor pushes
the body back by the same (``J``: the foot's Jacobian over that leg's hinges). These are internal
torques: what reaches the body does so through its contacts, and what the feet cannot give is
left to the capped root assist.

A force at the ankle that does not point at the centre of mass turns the body (a walker's
braking force, taken at the ankle ahead of it, pitches the trunk back). The feet's wrenches
therefore carry torques that cancel the forces' moment about the centre of mass, as far as the
soles take them without tipping: the centre of pressure each needs stays within ``sole_torque``
of its sole's reach from the ankle (:mod:`.soles`). The rest of the moment is left to the
orientation assist.

While a push on the trunk is being taken (the assist's horizontal pull yields), the legs give no
horizontal pull nor feed-forward either: the body gives to the push.

Frames: MuJoCo's (+Z up). Shapes: ``foot_friction`` ``(2,)`` per foot, left then right.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .body import Character
from .reference import Reference
from .soles import sole_frames, sole_torque, support_torques, wanted_force

__all__ = ["FootJacobians", "LegSupport"]

LEGS = (("left_upper_leg", "left_lower_leg", "left_foot"), ("right_upper_leg", "right_lower_leg", "right_foot"))


class FootJacobians:
    """The feet's Jacobians at their bodies' origins (MuJoCo's ``mj_jacBody``), worked out at
    most once per control tick for each foot and shared by the parts that need them (the
    support, the stance legs' setpoints): between the two, the state changes (the playback) but
    not the kinematics the Jacobians are taken from. Shapes: ``jacp``, ``jacr`` ``(2, 3, nv)``,
    left foot then right."""

    def __init__(self, character: Character) -> None:
        nv = character.model.nv
        self.jacp, self.jacr = np.zeros((2, 3, nv)), np.zeros((2, 3, nv))
        self._views = [(self.jacp[n], self.jacr[n]) for n in (0, 1)]
        self._feet = [character.body_id("left_foot"), character.body_id("right_foot")]
        self._tick = [-1, -1]

    def fill(self, model: mujoco.MjModel, data: mujoco.MjData, foot: int, tick: int) -> None:
        """Foot ``foot``'s (0 left, 1 right) at control tick ``tick``, unless already worked out then."""
        if self._tick[foot] != tick:
            jacp, jacr = self._views[foot]
            mujoco.mj_jacBody(model, data, jacp, jacr, self._feet[foot])
            self._tick[foot] = tick


@dataclass
class LegSupport:
    """Applies the stance legs' support torques to ``data.qfrc_applied`` once per control tick.

    The wanted force and the feet's wrenches are compiled (:mod:`.soles`): one call a tick after
    the feet's Jacobians, whose arguments cost more to pass than its arithmetic."""

    character: Character
    weight_fraction: float
    balance: float
    friction: float
    kp: float  # the root assist's stiffness (N/m) and damping (N s/m)
    kd: float
    feed_forward: float = 0.0
    sole_torque: float = 0.0
    jacobians: FootJacobians | None = None  # shared with the stance legs' setpoints; None: its own
    _jacobians: FootJacobians = field(init=False)
    _cols: np.ndarray = field(init=False)  # (2, L) the legs' DOF addresses
    _feet: np.ndarray = field(init=False)  # (2,) the feet's bodies
    _soles: np.ndarray = field(init=False)  # (2,) the feet's box geoms
    _frames: tuple[np.ndarray, np.ndarray, np.ndarray] = field(init=False)  # the soles' frames (.soles.sole_frames)
    _jacp: np.ndarray = field(init=False)  # (2, 3, nv) the feet's Jacobians
    _jacr: np.ndarray = field(init=False)
    _stance: np.ndarray = field(init=False)  # (2,) which feet stand this tick
    _gains: np.ndarray = field(init=False)  # (6,) .soles.wanted_force's
    _friction: np.ndarray = field(init=False)  # (2,)

    def __post_init__(self) -> None:
        c = self.character
        model = c.model
        self._cols = np.array([c.dof_adr[c.dofs_of(bones)] for bones in LEGS], dtype=np.int64)
        self._feet = np.array([c.body_id("left_foot"), c.body_id("right_foot")], dtype=np.int64)
        self._soles = np.array([c.geom_of(name) for name in ("left_foot", "right_foot")], dtype=np.int64)
        self._frames = sole_frames(model, self._soles.tolist())
        self._jacobians = self.jacobians if self.jacobians is not None else FootJacobians(c)
        self._jacp, self._jacr = self._jacobians.jacp, self._jacobians.jacr
        self._stance, self._friction = np.zeros(2, dtype=np.bool_), np.zeros(2)
        self._torque = np.zeros(3)
        normal, plane, reach = self._frames
        mass = c.total_mass_kg
        self._gains = np.array([self.weight_fraction * mass * 9.81, self.feed_forward * mass, self.balance * self.kp, self.balance * self.kd,
                                self.friction, 1.0 if self.balance > 0 else 0.0])
        self._constants = (self._feet, self._jacp, self._jacr, self._cols, self._soles, normal, plane, reach, float(self.sole_torque), float(self.friction),
                           self._gains)

    @property
    def active(self) -> bool:
        return self.weight_fraction > 0 or self.balance > 0 or self.feed_forward > 0

    def wanted(self, data: mujoco.MjData, root_pos: Sequence[float], root_vel: Sequence[float], com_acc: Sequence[float],
               yielding: bool) -> tuple[float, float, float]:
        """The force (x, y, z) wanted of the floor this tick (N), upward and within friction;
        ``root_pos`` and ``root_vel``: the reference root's (3 each), ``com_acc`` the reference
        centre of mass's acceleration (m/s^2)."""
        out = np.zeros(3)
        wanted_force(self._gains, data.qpos, data.qvel, np.asarray(root_pos, dtype=np.float64), np.asarray(root_vel, dtype=np.float64),
                     np.asarray(com_acc, dtype=np.float64), bool(yielding), out)
        x, y, z = out.tolist()
        return x, y, z

    def sole_torque_of(self, data: mujoco.MjData, n: int, want: Sequence[float], load: float) -> tuple[float, float, float]:
        """The torque ``want`` (N m, world frame, about the ankle) foot ``n`` is asked to add, cut
        to what its sole takes under its vertical force ``load`` (N) without tipping (:func:`.soles.sole_torque`)."""
        normal, plane, reach = self._frames
        sole_torque(data.geom_xmat[self._soles[n]], np.asarray(want, dtype=np.float64), float(load), int(normal[n]), plane[n], reach[n],
                    self.sole_torque, self._torque)
        x, y, z = self._torque.tolist()
        return x, y, z

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData, stance: list[int], foot_friction: Sequence[float], reference: Reference, tick: int,
              yielding: bool) -> None:
        """Add the stance legs' torques to ``data.qfrc_applied`` (``stance``: feet 0 and/or 1) at
        ``tick`` of ``reference``."""
        if not stance:
            return
        standing, friction, jacobians = self._stance, self._friction, self._jacobians
        for n in (0, 1):
            on = n in stance
            standing[n] = on
            friction[n] = foot_friction[n]
            if on:
                jacobians.fill(model, data, n, tick)
        support_torques(*self._constants, reference.root_pos, reference.root_vel, reference.com_acc, tick, bool(yielding), standing, friction,
                        data.qpos, data.qvel, data.xpos, data.subtree_com, data.geom_xmat, data.qfrc_applied)
