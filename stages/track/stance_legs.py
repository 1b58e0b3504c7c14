"""The stance legs' targets: the legs that stand put the pelvis where the reference has it.

The servos track the reference's leg angles. Over a foot that is planted somewhere else than the
reference's foot (it touched down early, short or to the side), those angles hold the pelvis
somewhere else than the reference's pelvis, and the root assist pulls it back against the legs.
Each control tick at levels 1 and 2, a stance leg's setpoints are instead the reference's angles
changed by ``gain`` times the smallest change that, with the foot where it is now, puts the
foot's position relative to the pelvis where it is relative to the reference's pelvis: one damped
least-squares step (the foot's positional Jacobian over the leg's six hinges, in the pelvis's
frame, from the current state). The servos then carry the pelvis toward its reference through the
floor, and the assist has less to pull. Only the position: holding the foot's orientation too
made the legs take up the pelvis's turns (a punch's trunk twist), and the lower body tracked
worse (the CMU punch's lower-body MPJPE 1.7 to 2.6 cm).

A leg takes the change in over ``ramp_s`` as it enters stance and lets it go as it leaves, so the
setpoints do not jump at a touchdown; while a push on the trunk is being taken (the assist
yields), the change goes too: the body gives.

Frames: MuJoCo's (+Z up). Shapes: a leg's Jacobian ``(3, 6)`` over hip (3), knee (1) and ankle
(2) hinges; setpoints ``(D,)`` in rig order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from numba import njit

from mocap.pipeline.rotations import to_matrix

from .body import Character
from .reference import Reference
from .support import LEGS, FootJacobians

__all__ = ["StanceLegs", "leg_change"]


@njit(cache=True, nogil=True)
def leg_change(jacp: np.ndarray, cols: np.ndarray, pelvis_mat: np.ndarray, pelvis_pos: np.ndarray, ref_mat: np.ndarray, ref_pos: np.ndarray,
               foot_pos: np.ndarray, q_now: np.ndarray, q_ref: np.ndarray, damping: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The least-squares change ``out`` ``(L,)`` of a leg's reference angles ``q_ref`` ``(L,)``
    that puts the foot at ``foot_pos`` relative to the reference pelvis (``ref_pos``, ``ref_mat``
    ``(9,)`` row-major), linearised at the current state: ``jacp`` ``(3, nv)`` the foot's
    positional Jacobian, ``cols`` ``(L,)`` the leg's DOFs, ``q_now`` ``(L,)`` its angles, the
    pelvis at ``pelvis_pos`` turned by ``pelvis_mat`` ``(9,)``."""
    n = cols.shape[0]
    jac = np.empty((3, n))
    for j in range(n):
        c = cols[j]
        for i in range(3):  # the pelvis's frame: R^T times the world column
            jac[i, j] = pelvis_mat[i] * jacp[0, c] + pelvis_mat[3 + i] * jacp[1, c] + pelvis_mat[6 + i] * jacp[2, c]
    error = np.empty(3)
    for i in range(3):
        want = ref_mat[i] * (foot_pos[0] - ref_pos[0]) + ref_mat[3 + i] * (foot_pos[1] - ref_pos[1]) + ref_mat[6 + i] * (foot_pos[2] - ref_pos[2])
        now = pelvis_mat[i] * (foot_pos[0] - pelvis_pos[0]) + pelvis_mat[3 + i] * (foot_pos[1] - pelvis_pos[1]) + pelvis_mat[6 + i] * (foot_pos[2] - pelvis_pos[2])
        moved = 0.0
        for j in range(n):
            moved += jac[i, j] * (q_ref[j] - q_now[j])
        error[i] = want - now - moved
    a = jac @ jac.T
    for i in range(3):
        a[i, i] += damping * damping
    y = np.linalg.solve(a, error)
    for j in range(n):
        out[j] = jac[0, j] * y[0] + jac[1, j] * y[1] + jac[2, j] * y[2]


@njit(cache=True, nogil=True)
def _adjust_legs(jacp: np.ndarray, cols: np.ndarray, hinges: np.ndarray, qpos_adr: np.ndarray, feet: np.ndarray, root_mat: np.ndarray,
                 root_pos: np.ndarray, q_ref: np.ndarray, lower: np.ndarray, upper: np.ndarray, damping: float, max_change: float,
                 xmat: np.ndarray, xpos: np.ndarray, tick: int, qpos: np.ndarray, shares: np.ndarray, ctrl_ref: np.ndarray,
                 ctrl: np.ndarray) -> None:  # pragma: no cover - compiled
    """The servos' setpoints ``ctrl[:D]`` from the reference's, ``ctrl_ref`` ``(T, D)`` at
    ``tick``, and :func:`leg_change` for each leg ``k`` with ``shares[k] > 0``, that share of it
    taken into them within ``max_change`` and the joint limits. Per leg (``(2, ...)``):
    ``jacp`` ``(2, 3, nv)`` its foot's Jacobian, ``cols`` and ``hinges`` ``(2, L)`` its DOF
    addresses and hinge indices, ``feet`` its foot body; ``root_mat`` ``(T, 9)``, ``root_pos``
    ``(T, 3)`` and ``q_ref`` ``(T, D)`` the reference, read at ``tick``. One call for both legs:
    a compiled call's arguments cost more to pass than its arithmetic."""
    for i in range(ctrl_ref.shape[1]):
        ctrl[i] = ctrl_ref[tick, i]
    n = hinges.shape[1]
    q_now, q_leg, change = np.empty(n), np.empty(n), np.empty(n)
    for k in range(2):
        if shares[k] <= 0.0:
            continue
        for j in range(n):
            q_now[j] = qpos[qpos_adr[hinges[k, j]]]
            q_leg[j] = q_ref[tick, hinges[k, j]]
        leg_change(jacp[k], cols[k], xmat[1], xpos[1], root_mat[tick], root_pos[tick], xpos[feet[k]], q_now, q_leg, damping, change)
        for j in range(n):
            h = hinges[k, j]
            step = shares[k] * min(max_change, max(-max_change, change[j]))
            ctrl[h] += min(upper[h], max(lower[h], q_leg[j] + step)) - q_leg[j]


@dataclass
class StanceLegs:
    """Changes the stance legs' servo setpoints each control tick (:meth:`adjust`)."""

    character: Character
    reference: Reference
    gain: float  # the share of the change taken (0 off, 1 all of it)
    ramp_s: float = 0.05
    max_change_rad: float = 0.4
    damping: float = 0.02
    jacobians: FootJacobians | None = None  # shared with the support; None: its own
    _jacobians: FootJacobians = field(init=False)
    _hinges: np.ndarray = field(init=False)  # (2, L) the legs' hinge indices
    _cols: np.ndarray = field(init=False)  # (2, L) their DOF addresses
    _feet: np.ndarray = field(init=False)  # (2,) the feet's bodies
    _weights: list[float] = field(init=False)
    _shares: np.ndarray = field(init=False)  # (2,) the change each leg takes this tick
    _root_mat: np.ndarray = field(init=False)  # (T, 9) the reference pelvis's rotations, row-major
    _jacp: np.ndarray = field(init=False)  # (2, 3, nv) the feet's Jacobians

    def __post_init__(self) -> None:
        c = self.character
        self._hinges = np.array([c.dofs_of(bones) for bones in LEGS], dtype=np.int64)
        self._cols = np.ascontiguousarray(c.dof_adr[self._hinges], dtype=np.int64)
        self._feet = np.array([c.body_id("left_foot"), c.body_id("right_foot")], dtype=np.int64)
        self._weights = [0.0, 0.0]
        self._shares = np.zeros(2)
        self._root_mat = np.ascontiguousarray(to_matrix(self.reference.root_quat).reshape(-1, 9))
        self._jacobians = self.jacobians if self.jacobians is not None else FootJacobians(c)
        self._jacp = self._jacobians.jacp
        self._step = 1.0 / max(1.0, self.ramp_s / self.reference.dt)
        ref = self.reference
        self._constants = (self._jacp, self._cols, self._hinges, np.ascontiguousarray(c.qpos_adr, dtype=np.int64), self._feet, self._root_mat,
                           ref.root_pos, ref.q, c.lower, c.upper, float(self.damping), float(self.max_change_rad))

    @property
    def active(self) -> bool:
        return self.gain > 0

    def adjust(self, model: mujoco.MjModel, data: mujoco.MjData, tick: int, stance: list[int], yielding: bool, ctrl_ref: np.ndarray,
               ctrl: np.ndarray) -> None:
        """Set the servos' setpoints ``ctrl[:D]`` (``data.ctrl``) to the reference's, ``ctrl_ref``
        ``(T, D)`` at ``tick``, changed for the legs in ``stance`` (0 left, 1 right)."""
        weights, shares, step, gain, jacobians = self._weights, self._shares, self._step, self.gain, self._jacobians
        for n in (0, 1):
            w = weights[n]
            if yielding or n not in stance:
                w = max(0.0, w - step)
            else:
                w = min(1.0, w + step)
            weights[n] = w
            shares[n] = gain * w
            if w > 0.0:
                jacobians.fill(model, data, n, tick)
        _adjust_legs(*self._constants, data.xmat, data.xpos, tick, data.qpos, shares, ctrl_ref, ctrl)
