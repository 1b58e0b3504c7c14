"""Joint angles: a bone's local rotation split into the angles of its rotational DOFs, and back.

A bone with DOF axes ``a1, a2, a3`` (signed coordinate axes, the first outermost) rotates by
``R = R(a1, t1) R(a2, t2) R(a3, t3)``, as a chain of hinges does in the physics engine. A ball joint
(three DOFs) is an intrinsic Euler decomposition in its axes' order; a universal joint (two) drops
the third angle, and a hinge (one) keeps the twist about its axis: composing the angles back gives
the nearest rotation the joint can make. Works in any frame, given the axes in that frame.

Shapes: ``F`` frames, ``B`` bones, ``D`` DOFs; ``dof_bone`` ``(D,)`` gives each DOF's bone and
``dof_axes`` ``(D, 3)`` its unit axis, DOFs of one bone consecutive and outermost first.
"""

from __future__ import annotations

import functools

import numpy as np

from . import rotations as rot
from .kernels import compose_clip_kernel, joint_spec, split_clip_kernel
from .rotations import FloatArray, IntArray

__all__ = ["split_angles", "compose_angles"]

_LETTERS = "XYZ"


def _letter(axis: FloatArray) -> tuple[str, float]:
    k = int(np.argmax(np.abs(axis)))
    return _LETTERS[k], float(np.sign(axis[k]))


def split_angles(
    local_quat_wxyz: FloatArray, dof_bone: IntArray, dof_axes: FloatArray, *, limits: tuple[FloatArray, FloatArray] | None = None
) -> FloatArray:
    """DOF angles ``(F, D)`` (radians) of local rotations ``(F, B, 4)``.

    Without ``limits`` the angles are continuous curves over the frames (unwrapped). With
    ``limits`` (lower and upper ``(D,)``), each frame's angles are the ones of the two Euler
    solutions of a ball or universal joint (``(a, b, c)`` and ``(a + pi, pi - b, c + pi)``, each in
    (-pi, pi]) that lies nearer to the limits (a universal joint's dropped third angle counting as
    limited to 0): the angles to clamp, never a multiple of 2 pi away from the box.
    """
    frames = local_quat_wxyz.shape[0]
    out = np.zeros((frames, len(dof_bone)))
    if limits is None:  # compiled over the whole clip
        bones, first, count, letters, signs, axes = _joint_tables(dof_bone, dof_axes)
        split_clip_kernel(np.ascontiguousarray(local_quat_wxyz, dtype=np.float64), bones, first, count, letters, signs,
                          np.ascontiguousarray(axes[:, 0]), out)
        return out
    for bone in np.unique(dof_bone):
        dofs = np.flatnonzero(dof_bone == bone)
        q = local_quat_wxyz[:, bone]
        if len(dofs) == 1:
            axis = dof_axes[dofs[0]]
            twist = 2.0 * rot.atan2(q[:, 1:] @ axis, q[:, 0])
            out[:, dofs[0]] = np.angle(np.exp(1j * twist))
            continue
        letters_of, signs_of = zip(*(_letter(dof_axes[d]) for d in dofs))
        order = "".join(letters_of) + "".join(c for c in _LETTERS if c not in letters_of)
        angles = _nearest_solution(rot.to_euler(q[None], order)[0], signs_of, limits[0][dofs], limits[1][dofs])
        for i, d in enumerate(dofs):
            out[:, d] = signs_of[i] * angles[:, i]
    return out


def _joint_tables(dof_bone: IntArray, dof_axes: FloatArray) -> tuple[IntArray, IntArray, IntArray, IntArray, FloatArray, FloatArray]:
    """Per bone with DOFs, for the compiled kernels: the bone, its first DOF, its DOF count
    ``(J,)``, its Euler order's axes (0 X, 1 Y, 2 Z) and their signs ``(J, 3)`` (a universal
    joint's third axis the one it lacks), and its DOF axes ``(J, 3, 3)`` (unused rows 0); read
    only, and worked out once per rig."""
    bone_of = np.ascontiguousarray(dof_bone, dtype=np.int64)
    axes_of = np.ascontiguousarray(dof_axes, dtype=np.float64)
    return _tables(bone_of.tobytes(), axes_of.tobytes())


@functools.lru_cache(maxsize=16)
def _tables(dof_bone_bytes: bytes, dof_axes_bytes: bytes) -> tuple[IntArray, IntArray, IntArray, IntArray, FloatArray, FloatArray]:
    dof_bone = np.frombuffer(dof_bone_bytes, dtype=np.int64)
    dof_axes = np.frombuffer(dof_axes_bytes, dtype=np.float64).reshape(-1, 3)
    bones = np.unique(dof_bone).astype(np.int64)
    first = np.array([int(np.flatnonzero(dof_bone == b)[0]) for b in bones], dtype=np.int64)
    count = np.array([int(np.sum(dof_bone == b)) for b in bones], dtype=np.int64)
    letters = np.zeros((len(bones), 3), dtype=np.int64)
    signs = np.ones((len(bones), 3))
    axes = np.zeros((len(bones), 3, 3))
    for j, (start, n) in enumerate(zip(first, count)):
        axes[j, :n] = dof_axes[start : start + n]
        letters[j], signs[j], _, _ = joint_spec(axes[j, :n], np.zeros(n), np.zeros(n))
    tables = (bones, first, count, letters, signs, axes)
    for table in tables:
        table.setflags(write=False)
    return tables


def _wrap(angles: FloatArray) -> FloatArray:
    out: FloatArray = np.angle(np.exp(1j * angles))
    return out


def _nearest_solution(angles: FloatArray, signs: tuple[float, ...], lower: FloatArray, upper: FloatArray) -> FloatArray:
    """Of the two Euler solutions ``(F, 3)`` of each frame, the one nearer the DOF limits."""
    first = _wrap(angles)
    second = _wrap(angles + np.array([np.pi, 0.0, np.pi]))
    second[:, 1] = _wrap(np.pi - angles[:, 1])
    count = len(lower)
    low = np.zeros(3)
    high = np.zeros(3)
    low[:count] = np.minimum(np.asarray(signs) * lower, np.asarray(signs) * upper)
    high[:count] = np.maximum(np.asarray(signs) * lower, np.asarray(signs) * upper)

    def outside(a: FloatArray) -> FloatArray:
        out: FloatArray = np.sum(np.maximum(a - high, 0.0) + np.maximum(low - a, 0.0), axis=-1)
        return out

    return np.where((outside(second) < outside(first))[:, None], second, first)


def compose_angles(angles: FloatArray, dof_bone: IntArray, dof_axes: FloatArray, num_bones: int) -> FloatArray:
    """Local rotations ``(F, B, 4)`` from DOF angles ``(F, D)``; bones without DOFs stay identity."""
    local = rot.identity((angles.shape[0], num_bones))
    if len(dof_bone):
        bones, first, count, _, _, axes = _joint_tables(dof_bone, dof_axes)
        compose_clip_kernel(np.ascontiguousarray(angles, dtype=np.float64), bones, first, count, axes, local)
    return local
