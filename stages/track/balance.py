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
from numba import njit

from .body import ROOT_POS, ROOT_VEL, Character
from .reference import Reference

__all__ = ["BalanceMonitor", "heading_frame", "way"]


def _tilts(quats: np.ndarray) -> np.ndarray:
    """Angle in degrees between each body's up axis (+Z) and the world's: the zz entry of its
    matrix, for ``quats`` ``(T, 4)`` (w, x, y, z)."""
    zz = 1.0 - 2.0 * (quats[:, 1] ** 2 + quats[:, 2] ** 2)
    return np.degrees(np.arccos(np.clip(zz, -1.0, 1.0)))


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
        # _lost's limits, and with the assist saturated a while (drifting that far is lost)
        self._limits = np.array([self.root_error_m, self.drift_error_m, self.hip_drop_ratio, self.tilt_deg, self.velocity_error_m_s])
        self._limits_saturated = self._limits.copy()
        self._limits_saturated[:2] = self.assist_drift_m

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
        armed = self._armed[tick]
        saturated = _assist_saturated(data.actuator_force, model.actuator_forcerange)
        self._saturated_s = self._saturated_s + dt if saturated else 0.0
        lost = _lost(self._limits, data.qpos, data.qvel, reference.root_pos, reference.root_vel, self._reference_tilt, tick, armed)
        if not lost and armed and self._saturated_s >= self.saturation_s:
            lost = _lost(self._limits_saturated, data.qpos, data.qvel, reference.root_pos, reference.root_vel, self._reference_tilt, tick, armed) \
                or self._com_outside_support(data)
        return self.direction(data, tick) if lost else None


@njit(cache=True, nogil=True)
def _assist_saturated(actuator_force: np.ndarray, forcerange: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Whether one of the assist's servos (the last three actuators) is at 98 % of its cap."""
    n = actuator_force.shape[0]
    for i in range(n - 3, n):
        cap = forcerange[i, 1]
        if cap > 0.0 and abs(actuator_force[i]) >= 0.98 * cap:
            return True
    return False


@njit(cache=True, nogil=True)
def _lost(limits: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, root_pos: np.ndarray, root_vel: np.ndarray, reference_tilt: np.ndarray,
          tick: int, armed: bool) -> bool:  # pragma: no cover - compiled
    """Whether the pelvis is lost at ``tick`` by ``limits`` ``(5,)``: its horizontal distance
    from the reference root (m) around a push and away from one, its height as a share of the
    reference's, its tilt beyond the reference's (degrees), and its horizontal velocity's
    difference from the reference's (m/s, around a push only). ``root_pos`` and ``root_vel``
    ``(T, 3)``; ``reference_tilt`` ``(T,)`` (MuJoCo's frame: +Z up)."""
    error = math.hypot(qpos[0] - root_pos[tick, 0], qpos[1] - root_pos[tick, 1])
    if error > (limits[0] if armed else limits[1]):
        return True
    if qpos[2] < limits[2] * root_pos[tick, 2]:
        return True
    x, y = qpos[4], qpos[5]
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))
    if tilt - reference_tilt[tick] > limits[3]:
        return True
    return armed and math.hypot(qvel[0] - root_vel[tick, 0], qvel[1] - root_vel[tick, 1]) > limits[4]
