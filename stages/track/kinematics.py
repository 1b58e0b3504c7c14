"""Forward kinematics of the character over whole trajectories, compiled.

MuJoCo's ``mj_kinematics`` works one state at a time; called from Python for every frame of a
clip it costs about 10 microseconds a frame, most of it the call. The character's tree is
simple enough to walk over all the frames at once: every body's frame has the identity rest
rotation, every joint sits at its body's origin (the builder places them so; :func:`frames`
refuses a model that breaks either), the root has three world-axis slides and a ball joint,
and every other joint is a hinge. Per body, in MuJoCo's order: the position is the parent's
plus the parent's rotation of the body's offset; the rotation is the parent's turned by each of
the body's joints in turn (slides move the position along their axis).

Frames: MuJoCo's (+Z up). Shapes: states ``(T, nq)``; positions ``(T, B, 3)`` and orientations
``(T, B, 4)`` over the bone bodies (the world body left out).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numba import njit

from mocap.pipeline.errors import StageError

__all__ = ["frames"]


@njit(cache=True, nogil=True)
def _walk(parent: np.ndarray, offset: np.ndarray, com_offset: np.ndarray, first_joint: np.ndarray, joint_count: np.ndarray, joint_type: np.ndarray,
          axis: np.ndarray, address: np.ndarray, qpos: np.ndarray, origins: np.ndarray, centres: np.ndarray,
          rotations: np.ndarray) -> None:  # pragma: no cover - compiled
    """``origins`` and ``centres`` ``(T, B, 3)``: each bone body's origin and centre of mass for
    each state of ``qpos`` ``(T, nq)``, and ``rotations`` ``(T, B, 4)`` its orientation (w, x, y, z). Per body ``b`` (1..B, in tree order): ``parent``,
    ``offset`` and ``com_offset`` ``(nbody, 3)`` in the parent's and its own frame, its joints
    ``first_joint[b]`` onward (``joint_count[b]`` of them; types MuJoCo's: 2 slide, 1 ball,
    3 hinge), with ``axis`` ``(njnt, 3)`` and qpos ``address`` ``(njnt,)``."""
    nbody = parent.shape[0]
    quat = np.empty((nbody, 4))
    pos = np.empty((nbody, 3))
    for t in range(qpos.shape[0]):
        quat[0, 0], quat[0, 1], quat[0, 2], quat[0, 3] = 1.0, 0.0, 0.0, 0.0
        pos[0, 0] = pos[0, 1] = pos[0, 2] = 0.0
        for b in range(1, nbody):
            p = parent[b]
            w, x, y, z = quat[p, 0], quat[p, 1], quat[p, 2], quat[p, 3]
            ox, oy, oz = offset[b, 0], offset[b, 1], offset[b, 2]
            # the parent's rotation of the offset: v + 2 w (u x v) + 2 u x (u x v)
            cx, cy, cz = y * oz - z * oy, z * ox - x * oz, x * oy - y * ox
            px = pos[p, 0] + ox + 2.0 * (w * cx + y * cz - z * cy)
            py = pos[p, 1] + oy + 2.0 * (w * cy + z * cx - x * cz)
            pz = pos[p, 2] + oz + 2.0 * (w * cz + x * cy - y * cx)
            for j in range(first_joint[b], first_joint[b] + joint_count[b]):
                a = address[j]
                kind = joint_type[j]
                if kind == 2:  # a slide along its axis, turned by the body's rotation so far
                    ax, ay, az, s = axis[j, 0], axis[j, 1], axis[j, 2], qpos[t, a]
                    cx, cy, cz = y * az - z * ay, z * ax - x * az, x * ay - y * ax
                    px += s * (ax + 2.0 * (w * cx + y * cz - z * cy))
                    py += s * (ay + 2.0 * (w * cy + z * cx - x * cz))
                    pz += s * (az + 2.0 * (w * cz + x * cy - y * cx))
                    continue
                if kind == 1:  # a ball: its quaternion
                    bw, bx, by, bz = qpos[t, a], qpos[t, a + 1], qpos[t, a + 2], qpos[t, a + 3]
                else:  # a hinge: its angle about its axis
                    half = 0.5 * qpos[t, a]
                    s = math.sin(half)
                    bw, bx, by, bz = math.cos(half), axis[j, 0] * s, axis[j, 1] * s, axis[j, 2] * s
                w, x, y, z = (w * bw - x * bx - y * by - z * bz, w * bx + x * bw + y * bz - z * by,
                              w * by - x * bz + y * bw + z * bx, w * bz + x * by - y * bx + z * bw)
                norm = math.sqrt(w * w + x * x + y * y + z * z)
                w, x, y, z = w / norm, x / norm, y / norm, z / norm
            quat[b, 0], quat[b, 1], quat[b, 2], quat[b, 3] = w, x, y, z
            pos[b, 0], pos[b, 1], pos[b, 2] = px, py, pz
            origins[t, b - 1, 0], origins[t, b - 1, 1], origins[t, b - 1, 2] = px, py, pz
            rotations[t, b - 1, 0], rotations[t, b - 1, 1], rotations[t, b - 1, 2], rotations[t, b - 1, 3] = w, x, y, z
            ox, oy, oz = com_offset[b, 0], com_offset[b, 1], com_offset[b, 2]
            cx, cy, cz = y * oz - z * oy, z * ox - x * oz, x * oy - y * ox
            centres[t, b - 1, 0] = px + ox + 2.0 * (w * cx + y * cz - z * cy)
            centres[t, b - 1, 1] = py + oy + 2.0 * (w * cy + z * cx - x * cz)
            centres[t, b - 1, 2] = pz + oz + 2.0 * (w * cz + x * cy - y * cx)


def frames(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bone bodies' origins and centres of mass ``(T, B, 3)`` and orientations ``(T, B, 4)``
    (w, x, y, z) for states ``qpos`` ``(T, nq)``."""
    types = model.jnt_type
    if (np.any(np.abs(model.body_quat[1:] - (1.0, 0.0, 0.0, 0.0)) > 0.0) or np.any(model.jnt_pos != 0.0)
            or np.any(types == int(mujoco.mjtJoint.mjJNT_FREE)) or np.any(model.qpos0[model.jnt_qposadr[types == int(mujoco.mjtJoint.mjJNT_HINGE)]] != 0.0)
            or np.any(model.qpos0[model.jnt_qposadr[types == int(mujoco.mjtJoint.mjJNT_SLIDE)]] != 0.0)):
        raise StageError("track: expected a character whose bodies have identity rest rotations and joints at their origins, got another model")
    nbody = model.nbody
    origins = np.empty((qpos.shape[0], nbody - 1, 3))
    centres = np.empty_like(origins)
    rotations = np.empty((qpos.shape[0], nbody - 1, 4))
    _walk(model.body_parentid.astype(np.int64), model.body_pos, model.body_ipos, model.body_jntadr.astype(np.int64), model.body_jntnum.astype(np.int64),
          types.astype(np.int64), model.jnt_axis, model.jnt_qposadr.astype(np.int64), np.ascontiguousarray(qpos, dtype=np.float64), origins, centres,
          rotations)
    return origins, centres, rotations
