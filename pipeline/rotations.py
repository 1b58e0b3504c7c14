"""Rotation math on unit quaternions stored (w, x, y, z), vectorised over leading axes.

Glossary of the representations used in mocap:

- ``quat_wxyz``: unit quaternion (w, x, y, z), MuJoCo's order, shape ``(..., 4)``. The sign is free
  (q and -q are the same rotation); functions here never rely on it.
- ``euler_rad`` with an ``order`` such as ``"ZXY"``: intrinsic rotations applied in the order the
  letters are written, as in BVH ``CHANNELS ... Zrotation Xrotation Yrotation``: the rotation is
  ``R = Rz @ Rx @ Ry`` and maps a child-frame vector into the parent frame.
- ``matrix``: 3x3 rotation matrices, shape ``(..., 3, 3)``, acting on column vectors.

Other libraries (glTF, scipy) store (x, y, z, w); convert only at the boundary with
:func:`wxyz_to_xyzw` and :func:`xyzw_to_wxyz`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
#: Integer arrays (indices, counts).
IntArray = NDArray[np.int64]
#: An array of any element type (a bundle's arrays, a reader's raw values).
AnyArray = NDArray[Any]
#: Per-element flags (the frames a foot is planted).
BoolArray = NDArray[np.bool_]

_AXES = {"X": 0, "Y": 1, "Z": 2}


def atan2(y: FloatArray, x: FloatArray) -> FloatArray:
    """``np.arctan2`` on contiguous copies of its arguments, so that it is reproducible.

    NumPy's vectorised float64 ``arctan2`` can round the last bit differently from call to call
    when an argument is a strided view (seen with numpy 1.26 on AVX-512 machines: the same input
    gave two results depending on where its temporaries sat in memory). Contiguous inputs take one
    code path every time, which keeps a stage's output identical between runs.
    """
    return np.arctan2(np.ascontiguousarray(y, dtype=np.float64), np.ascontiguousarray(x, dtype=np.float64))


def identity(shape: tuple[int, ...] = ()) -> FloatArray:
    """Identity quaternions of shape ``shape + (4,)``."""
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


def multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), broadcast over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def conjugate(q: FloatArray) -> FloatArray:
    """Inverse of a unit quaternion."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., 1:] *= -1.0
    return out


def rotate(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def normalize(q: FloatArray) -> FloatArray:
    """Scale quaternions to unit length."""
    out: FloatArray = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def from_axis_angle(axis: FloatArray, angle_rad: FloatArray) -> FloatArray:
    """Quaternions for rotations by ``angle_rad`` ``(...)`` about unit ``axis`` ``(..., 3)``."""
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    return np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * axis), axis=-1)


def from_euler(euler_rad: FloatArray, order: str) -> FloatArray:
    """Quaternions from intrinsic Euler angles ``(..., 3)`` in ``order`` (e.g. ``"ZXY"``).

    ``euler_rad[..., i]`` is the angle about axis ``order[i]``.
    """
    order = order.upper()
    if len(order) != 3 or any(c not in _AXES for c in order):
        raise ValueError(f"expected a rotation order of three letters from XYZ, got {order!r}")
    euler_rad = np.asarray(euler_rad, dtype=np.float64)
    half = 0.5 * euler_rad
    c = np.cos(half)
    s = np.sin(half)
    factors = []
    for i, letter in enumerate(order):
        q = np.zeros(euler_rad.shape[:-1] + (4,))
        q[..., 0] = c[..., i]
        q[..., 1 + _AXES[letter]] = s[..., i]
        factors.append(q)
    return multiply(multiply(factors[0], factors[1]), factors[2])


def to_euler(q: FloatArray, order: str) -> FloatArray:
    """Intrinsic Euler angles ``(..., 3)`` in radians for ``order``; inverse of :func:`from_euler`.

    The middle angle lies in [-pi/2, pi/2]. Consecutive rows along the first axis are unwrapped
    (multiples of 2 pi added) so that curves stay continuous; the rotations are unchanged. Rows in
    gimbal lock (middle angle at +-pi/2) are solved by scipy.
    """
    order = order.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"expected a rotation order that is a permutation of XYZ, got {order!r}")
    q = np.asarray(q, dtype=np.float64)
    i, j, k = (_AXES[c] for c in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    m = to_matrix(q)
    cos_middle = np.hypot(np.ascontiguousarray(m[..., i, i]), np.ascontiguousarray(m[..., i, j]))
    angles = np.stack(
        (
            atan2(-sign * m[..., j, k], m[..., k, k]),
            atan2(sign * m[..., i, k], cos_middle),
            atan2(-sign * m[..., i, j], m[..., i, i]),
        ),
        axis=-1,
    )
    locked = cos_middle < 1e-9
    if np.any(locked):
        import warnings

        from scipy.spatial.transform import Rotation

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Gimbal lock detected": expected, the result is exact
            angles[locked] = Rotation.from_quat(wxyz_to_xyzw(q[locked])).as_euler(order)
    if angles.ndim >= 2 and angles.shape[0] > 1:
        angles = np.unwrap(angles, axis=0)
    return angles


def to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    q = np.asarray(q)
    if q.dtype != np.float64:  # NumPy's own promotion of other types, as the products give it
        w, x, y, z = np.moveaxis(q, -1, 0)
        return np.stack(
            (
                np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
                np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
                np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
            ),
            axis=-2,
        )
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (yy + zz)
    out[..., 0, 1] = 2 * (xy - wz)
    out[..., 0, 2] = 2 * (xz + wy)
    out[..., 1, 0] = 2 * (xy + wz)
    out[..., 1, 1] = 1 - 2 * (xx + zz)
    out[..., 1, 2] = 2 * (yz - wx)
    out[..., 2, 0] = 2 * (xz - wy)
    out[..., 2, 1] = 2 * (yz + wx)
    out[..., 2, 2] = 1 - 2 * (xx + yy)
    return out


def from_matrix(m: FloatArray) -> FloatArray:
    """Unit quaternions (w >= 0) of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: each matrix is read from the largest of w, x, y, z, so no branch divides by
    a small number. Most rotations of a skeleton are under 120 degrees, where w leads; the others
    are taken separately.
    """
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    flat = m.reshape(-1, 9)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = np.ascontiguousarray(flat.T)
    trace = m00 + m11 + m22
    w = 0.5 * np.sqrt(np.maximum(1.0 + trace, 0.0))
    q = np.empty((len(flat), 4))
    leads = w >= 0.5  # 4 w^2 = 1 + trace >= 1 >= 1 + 2 m_ii - trace: w is the largest component
    d = 0.25 / np.where(leads, w, 1.0)
    q[:, 0] = w
    q[:, 1] = (m21 - m12) * d
    q[:, 2] = (m02 - m20) * d
    q[:, 3] = (m10 - m01) * d
    rest = np.nonzero(~leads)[0]
    if len(rest):
        a = [v[rest] for v in (m00, m01, m02, m10, m11, m12, m20, m21, m22)]
        q[rest] = _shepperd(*a)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, :1] < 0.0, -q, q)
    return q.reshape(shape + (4,))


def _shepperd(m00: FloatArray, m01: FloatArray, m02: FloatArray, m10: FloatArray, m11: FloatArray, m12: FloatArray, m20: FloatArray, m21: FloatArray, m22: FloatArray) -> FloatArray:
    """Quaternions ``(N, 4)`` of matrices given by their entries, each from its largest component."""
    leads = np.stack((1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22), axis=-1)
    big = 0.5 * np.sqrt(np.maximum(leads, 0.0))
    sums = {  # 4 * (component pair products): (w x, w y, w z, x y, x z, y z)
        (0, 1): m21 - m12, (0, 2): m02 - m20, (0, 3): m10 - m01,
        (1, 2): m01 + m10, (1, 3): m02 + m20, (2, 3): m12 + m21,
    }
    which = np.argmax(leads, axis=-1)
    q = np.zeros((len(m00), 4))
    for lead in range(4):
        i = np.nonzero(which == lead)[0]
        if not len(i):
            continue
        top = big[i, lead]
        q[i, lead] = top
        scale = 0.25 / top
        for other in range(4):
            if other != lead:
                q[i, other] = sums[(min(lead, other), max(lead, other))][i] * scale
    return q


def angle_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Rotation angle in radians of ``conj(a) * b``, in [0, pi]; sign-independent."""
    d = np.abs(np.sum(a * b, axis=-1))
    out: FloatArray = 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
    return out


def wxyz_to_xyzw(q: FloatArray) -> FloatArray:
    """Reorder (w, x, y, z) to (x, y, z, w) for scipy, glTF and others."""
    return np.concatenate((q[..., 1:], q[..., :1]), axis=-1)


def xyzw_to_wxyz(q: FloatArray) -> FloatArray:
    """Reorder (x, y, z, w) to mocap's (w, x, y, z)."""
    return np.concatenate((q[..., 3:], q[..., :3]), axis=-1)
