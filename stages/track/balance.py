"""Balance-loss detection for level 3, from more than one signal.

Signals, checked every control tick:

- the root assist saturated (its force at the cap) for ``saturation_s``, and either the centre of
  mass left the support polygon (the feet's ground contacts, grown by ``support_margin_m``) or the
  pelvis is already ``assist_drift_m`` away from the reference root; this one only while a
  perturbation acts and for ``after_push_s`` after it (``pushed``): unpushed, a saturated assist
  means the body is behind its reference (a landing off the mark, a foot that slid), which the
  assist pulls back, not a fall; a body that really goes down trips the next two signals;
- position deviation: the pelvis is ``root_error_m`` away from the reference root horizontally
  around a perturbation (as the saturation signal is armed), ``drift_error_m`` otherwise, or has
  dropped below ``hip_drop_ratio`` of the reference root's height (a body that runs crouched, its
  legs short of the reference's push-off, is upright and supported, not falling). Unpushed, a
  pelvis off its reference is mostly a body whose planted feet did not follow the reference's
  own sliding or pivoting feet: upright, on its feet, and pulled back by the assist;
- the trunk tilts ``tilt_deg`` more than the reference's (pose deviation);
- velocity deviation (the paper's signal, taken at the root): around a perturbation, the
  pelvis's horizontal velocity is ``velocity_error_m_s`` (0.9 m/s) off the reference's. At
  0.8 m/s, a 40 N s push from the front at two moments of the walk brushed the threshold
  (0.81 m/s) while the body stood upright 7 cm off its path, and was taken for a fall; a strong
  push that stops the walk still passes 0.9 m/s at once. A push that stops
  a walk is a fall even while the pelvis is still over its feet: tracking the walk on, the legs
  would only carry the body over them again.

The fall direction is the way the body is going, relative to the character's heading: the
horizontal displacement of the pelvis from the reference plus its velocity over 0.2 s, split into
forward/back/left/right by the larger component.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .body import ASSIST, ROOT_POS, ROOT_QUAT, ROOT_VEL, Character
from .reference import Reference

__all__ = ["BalanceMonitor", "heading_frame", "way"]


def _tilt(quat: np.ndarray) -> float:
    """Angle in degrees between a body's up axis (+Z) and the world's: the zz entry of its matrix
    (``quat`` w, x, y, z)."""
    _, x, y, _ = quat.tolist()
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _tilts(quats: np.ndarray) -> list[float]:
    """:func:`_tilt` of each of ``quats`` ``(T, 4)``."""
    zz = 1.0 - 2.0 * (quats[:, 1] ** 2 + quats[:, 2] ** 2)
    return np.degrees(np.arccos(np.clip(zz, -1.0, 1.0))).tolist()


def heading_frame(root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The character's horizontal forward and left unit vectors ``(3,)`` for a root orientation
    (w, x, y, z; MuJoCo's frame, where the rest pose faces +X with its left at +Y)."""
    forward = np.zeros(3)
    mujoco.mju_rotVecQuat(forward, np.array([1.0, 0.0, 0.0]), root_quat)
    forward[2] = 0.0
    forward /= max(1e-9, float(np.linalg.norm(forward)))
    return forward, np.array([-forward[1], forward[0], 0.0])


def way(vector: np.ndarray, forward: np.ndarray, left: np.ndarray) -> tuple[str, float]:
    """Which way ``vector`` ``(3,)`` points relative to a heading (``front``, ``back``, ``left`` or
    ``right``, by its larger horizontal component) and its horizontal length."""
    along, side = float(vector @ forward), float(vector @ left)
    if abs(along) >= abs(side):
        name = "front" if along > 0 else "back"
    else:
        name = "left" if side > 0 else "right"
    return name, math.hypot(along, side)


@dataclass
class BalanceMonitor:
    """Callable once per control tick; returns the fall direction when balance is lost."""

    character: Character
    reference: Reference
    max_force_n: float
    saturation_s: float = 0.15
    support_margin_m: float = 0.05
    assist_drift_m: float = 0.12
    root_error_m: float = 0.3
    drift_error_m: float = 0.6
    hip_drop_ratio: float = 0.6
    tilt_deg: float = 40.0
    velocity_error_m_s: float = 0.9
    pushed: tuple[tuple[float, float], ...] = ()  # (start, end) of each perturbation, seconds
    after_push_s: float = 1.5
    _saturated_s: float = 0.0

    def __post_init__(self) -> None:
        model = self.character.model
        self._feet = {self.character.body_id("left_foot"), self.character.body_id("right_foot")}
        self._ground = model.geom("ground").id
        r = self.reference
        self._reference_tilt = _tilts(r.root_quat)
        t = np.arange(r.ticks) * r.dt
        armed = np.zeros(r.ticks, dtype=bool)
        for start, end in self.pushed:
            armed |= (start <= t) & (t <= end + self.after_push_s)
        self._armed = armed.tolist()  # per tick: around a perturbation

    def direction(self, data: mujoco.MjData, tick: int) -> str:
        going = (data.qpos[ROOT_POS] - self.reference.root_pos[tick]) + 0.2 * (data.qvel[ROOT_VEL] - self.reference.root_vel[tick])
        return way(going, *heading_frame(self.reference.root_quat[tick]))[0]

    def _com_outside_support(self, data: mujoco.MjData) -> bool:
        model = self.character.model
        points = []
        for i in range(data.ncon):
            g1, g2 = data.contact.geom1[i], data.contact.geom2[i]
            other = g2 if g1 == self._ground else (g1 if g2 == self._ground else -1)
            if other >= 0 and int(model.geom_bodyid[other]) in self._feet:
                points.append(data.contact.pos[i][:2])
        if not points:
            return True
        com = data.subtree_com[1][:2]
        pts = np.array(points)
        lo, hi = pts.min(axis=0) - self.support_margin_m, pts.max(axis=0) + self.support_margin_m
        return bool(np.any(com < lo) or np.any(com > hi))

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData, reference: Reference, tick: int, dt: float) -> str | None:
        x, y, z = data.qpos[ROOT_POS].tolist()
        rx, ry, rz = reference.root_pos_rows[tick]
        root_error = math.hypot(x - rx, y - ry)  # horizontal; MuJoCo's +Z is up
        dropped = z < self.hip_drop_ratio * rz
        fx, fy, fz = data.actuator_force[ASSIST].tolist()
        lx, ly, lz = model.actuator_forcerange[ASSIST, 1].tolist()
        saturated = (lx > 0 and abs(fx) >= 0.98 * lx) or (ly > 0 and abs(fy) >= 0.98 * ly) or (lz > 0 and abs(fz) >= 0.98 * lz)
        self._saturated_s = self._saturated_s + dt if saturated else 0.0
        tilt_excess = _tilt(data.qpos[ROOT_QUAT]) - self._reference_tilt[tick]
        armed = self._armed[tick]
        if armed:
            vx, vy, _ = data.qvel[ROOT_VEL].tolist()
            rvx, rvy, _ = reference.root_vel_rows[tick]
            deviating = math.hypot(vx - rvx, vy - rvy) > self.velocity_error_m_s
        else:
            deviating = False
        lost = (
            root_error > (self.root_error_m if armed else self.drift_error_m)
            or dropped
            or tilt_excess > self.tilt_deg
            or deviating
            or (armed and self._saturated_s >= self.saturation_s and (root_error > self.assist_drift_m or self._com_outside_support(data)))
        )
        return self.direction(data, tick) if lost else None
