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

import numpy as np

from . import rotations as rot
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
    by_order: dict[str, list[tuple[IntArray, tuple[float, ...], int]]] = {}  # ball and universal joints, free of limits
    for bone in np.unique(dof_bone):
        dofs = np.flatnonzero(dof_bone == bone)
        q = local_quat_wxyz[:, bone]
        if len(dofs) == 1:
            axis = dof_axes[dofs[0]]
            twist = 2.0 * rot.atan2(q[:, 1:] @ axis, q[:, 0])
            out[:, dofs[0]] = np.angle(np.exp(1j * twist))
            continue
        letters, signs = zip(*(_letter(dof_axes[d]) for d in dofs))
        order = "".join(letters) + "".join(c for c in _LETTERS if c not in letters)
        if limits is None:
            by_order.setdefault(order, []).append((dofs, signs, int(bone)))
            continue
        angles = _nearest_solution(rot.to_euler(q[None], order)[0], signs, limits[0][dofs], limits[1][dofs])
        for i, d in enumerate(dofs):
            out[:, d] = signs[i] * angles[:, i]
    # The bones that share an Euler order in one call: the same arithmetic element by element.
    for order, joints in by_order.items():
        angles = rot.to_euler(local_quat_wxyz[:, [bone for _, _, bone in joints]], order)  # (F, J, 3)
        for j, (dofs, signs, _) in enumerate(joints):
            for i, d in enumerate(dofs):
                out[:, d] = signs[i] * angles[:, j, i]
    return out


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
    hinges = rot.from_axis_angle(np.asarray(dof_axes)[None], angles)  # (F, D, 4)
    # Each bone's k-th DOF (outermost first) in one product over the bones that have one.
    position = np.zeros(len(dof_bone), dtype=np.int64)
    for d in range(1, len(dof_bone)):
        position[d] = position[d - 1] + 1 if dof_bone[d] == dof_bone[d - 1] else 0
    for k in range(int(position.max(initial=-1)) + 1):
        dofs = np.flatnonzero(position == k)
        bones = np.asarray(dof_bone)[dofs]
        local[:, bones] = rot.multiply(local[:, bones], hinges[:, dofs])
    return local
