"""The stance feet's wrenches on the floor, compiled: the legs' support torques of one control tick.

What :class:`~.support.LegSupport` asks of the floor is shared among the stance feet, each foot's
share cut to its friction, and the shares' moment about the centre of mass cancelled by the soles
as far as each can take it without tipping; each leg then gives its foot's wrench ``w`` by joint
torques ``-J^T w``. A sole's torque is the one a centre of pressure under the sole gives: the
centre of pressure it needs, from the ankle, is kept within ``share`` of the sole's reach (its box
from the ankle, toward the toes, the heel and either side), and a sole gives no twist about its
normal (its torsional friction is a few millimetres).

Everything here runs compiled, on whole arrays, once per tick: a tick's Python would otherwise
cost more than its arithmetic.

Frames: MuJoCo's (+Z up). Shapes: per foot (left, right) ``(2, ...)``; ``L`` hinges per leg; a
sole's frame ``normal`` ``(2,)`` (the box's thinnest axis), ``plane`` ``(2, 2)`` its two other
axes, ``reach`` ``(2, 2, 2)`` how far the sole reaches from the ankle along each of them, back
then forward (m).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

__all__ = ["sole_frames", "sole_torque", "support_torques", "wanted_force"]


def sole_frames(model: mujoco.MjModel, geoms: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each box sole's normal axis, its in-plane axes and its reach from the ankle (the foot body's
    origin), in the box's frame: ``(2,)``, ``(2, 2)`` and ``(2, 2, 2)``."""
    normal = np.zeros(len(geoms), dtype=np.int64)
    plane = np.zeros((len(geoms), 2), dtype=np.int64)
    reach = np.zeros((len(geoms), 2, 2))
    for n, geom in enumerate(geoms):
        half = model.geom_size[geom]
        normal[n] = int(np.argmin(half))
        plane[n] = [k for k in range(3) if k != normal[n]]
        turn = np.zeros(9)
        mujoco.mju_quat2Mat(turn, model.geom_quat[geom])
        ankle = -turn.reshape(3, 3).T @ model.geom_pos[geom]  # the body's origin in the box's frame
        for i, k in enumerate(plane[n]):
            reach[n, i] = (-half[k] - ankle[k], half[k] - ankle[k])
    return normal, plane, reach


@njit(cache=True, nogil=True)
def _cross_sign(i: int, j: int) -> float:  # pragma: no cover - compiled
    """The sign of axis ``3 - i - j`` in ``e_i x e_j`` (``i != j``): +1 for x y, y z, z x."""
    return 1.0 if (j - i) % 3 == 1 else -1.0


@njit(cache=True, nogil=True)
def sole_torque(axes: np.ndarray, want: np.ndarray, load: float, normal: int, plane: np.ndarray, reach: np.ndarray, share: float,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out`` ``(3,)``: the torque ``want`` (world, N m, about the ankle) cut to what a sole whose
    rotation is ``axes`` ``(9,)`` (row-major: the box's axes are its columns) gives under its
    vertical force ``load`` (N), its centre of pressure within ``share`` of its ``reach``
    ``(2, 2)`` along its ``plane`` axes ``(2,)``."""
    out[0] = out[1] = out[2] = 0.0
    if load <= 0.0:
        return
    tau = np.empty(3)
    for i in range(3):
        tau[i] = axes[i] * want[0] + axes[3 + i] * want[1] + axes[6 + i] * want[2]
    up = 1.0 if axes[6 + normal] >= 0.0 else -1.0  # the normal axis, the way that points up
    local = np.zeros(3)
    for i in range(2):
        a = plane[i]
        other = 3 - normal - a
        # tau = d x (F u) with d the centre of pressure from the ankle: d = (u x tau) / F.
        d = up * _cross_sign(a, normal) * tau[other] / load
        d = max(share * reach[i, 0], min(share * reach[i, 1], d))
        local[other] = up * load * d * _cross_sign(a, normal)
    for i in range(3):
        out[i] = axes[3 * i] * local[0] + axes[3 * i + 1] * local[1] + axes[3 * i + 2] * local[2]


@njit(cache=True, nogil=True)
def wanted_force(gains: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, root_pos: np.ndarray, root_vel: np.ndarray, com_acc: np.ndarray,
                 yielding: bool, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out`` ``(3,)``: the force wanted of the floor (N), upward and within friction. ``gains``
    ``(6,)``: the weight carried (N), the mass the reference's centre-of-mass acceleration
    ``com_acc`` ``(3,)`` is asked for (kg), the pull's stiffness (N/m) and damping (N s/m)
    toward the reference root (``root_pos``, ``root_vel``), the friction share, and 1 if the
    pull is on; the body's root is ``qpos[0:3]``, moving at ``qvel[0:3]``."""
    weight, mass, kp, kd, friction, pull = gains[0], gains[1], gains[2], gains[3], gains[4], gains[5]
    out[0] = out[1] = 0.0
    out[2] = weight
    if not yielding:
        for i in range(3):
            out[i] += mass * com_acc[i]
            if pull > 0.0:
                out[i] += kp * (root_pos[i] - qpos[i]) + kd * (root_vel[i] - qvel[i])
    out[2] = max(0.0, out[2])
    side = np.hypot(out[0], out[1])
    if side > friction * out[2]:
        scale = friction * out[2] / side
        out[0] *= scale
        out[1] *= scale


@njit(cache=True, nogil=True)
def support_torques(feet: np.ndarray, jacp: np.ndarray, jacr: np.ndarray, cols: np.ndarray, soles: np.ndarray, normal: np.ndarray, plane: np.ndarray,
                    reach: np.ndarray, share: float, friction: float, gains: np.ndarray, root_pos: np.ndarray, root_vel: np.ndarray, com_acc: np.ndarray,
                    tick: int, yielding: bool, stance: np.ndarray, foot_friction: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                    xpos: np.ndarray, subtree_com: np.ndarray, geom_xmat: np.ndarray, qfrc: np.ndarray) -> None:  # pragma: no cover - compiled
    """Subtract from ``qfrc`` ``(nv,)`` each stance leg's ``J^T w`` for the force wanted of the
    floor (N, :func:`wanted_force` with ``gains`` on the reference's ``(T, 3)`` rows at ``tick``). ``stance`` ``(2,)`` which feet stand; ``jacp``, ``jacr`` ``(2, 3, nv)`` the
    feet's Jacobians at their bodies' origins (filled for the stance feet); ``cols`` ``(2, L)``
    the legs' DOFs; ``share`` the share of the soles' reach their torques may use (0: none);
    ``subtree_com`` MuJoCo's ``(nbody, 3)``, of which body 1's is the body's centre of mass."""
    com = subtree_com[1]
    wanted = np.empty(3)
    wanted_force(gains, qpos, qvel, root_pos[tick], root_vel[tick], com_acc[tick], yielding, wanted)
    forces = np.zeros((2, 3))
    weights = np.zeros(2)
    count = 0
    for n in range(2):
        if stance[n]:
            count += 1
    if count == 0:
        return
    for n in range(2):  # more to the foot nearer the centre of mass
        if stance[n]:
            weights[n] = 1.0 if count == 1 else 1.0 / (np.hypot(com[0] - xpos[feet[n], 0], com[1] - xpos[feet[n], 1]) + 0.05)
    total = weights[0] + weights[1]
    moment = np.zeros(3)
    load = 0.0
    for n in range(2):
        if not stance[n]:
            continue
        part = weights[n] / total
        sx, sy, sz = wanted[0] * part, wanted[1] * part, wanted[2] * part
        side = np.hypot(sx, sy)
        grip = friction * foot_friction[n] * sz
        if side > grip:  # a foot that slides cannot push sideways
            sx, sy = sx * grip / side, sy * grip / side
        forces[n, 0], forces[n, 1], forces[n, 2] = sx, sy, sz
        ax, ay, az = xpos[feet[n], 0] - com[0], xpos[feet[n], 1] - com[1], xpos[feet[n], 2] - com[2]
        moment[0] += ay * sz - az * sy
        moment[1] += az * sx - ax * sz
        moment[2] += ax * sy - ay * sx
        load += sz
    torque, want = np.zeros(3), np.empty(3)
    for n in range(2):
        if not stance[n]:
            continue
        if share > 0.0 and load > 0.0:
            # The soles cancel the forces' moment about the centre of mass between them, by their
            # shares of the load (standing, the two feet's moments about the forward axis cancel
            # each other: neither sole need roll).
            part = forces[n, 2] / load
            for i in range(3):
                want[i] = -moment[i] * part
            sole_torque(geom_xmat[soles[n]], want, forces[n, 2], normal[n], plane[n], reach[n], share, torque)
        for j in range(cols.shape[1]):  # this foot's wrench reaches only the root and its own leg
            c = cols[n, j]
            given = 0.0
            for i in range(3):
                given += jacp[n, i, c] * forces[n, i] + jacr[n, i, c] * torque[i]
            qfrc[c] -= given
