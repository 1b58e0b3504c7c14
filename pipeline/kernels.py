"""Compiled scalar kernels (numba): the vector, quaternion, matrix and joint-angle math of one frame,
and forward kinematics over a whole clip.

NumPy pays a few microseconds per call whatever the array's size; a clip's frames are few (a few
hundred) and a retarget makes thousands of small steps per frame, so the per-frame math runs
compiled instead, frame after frame. Everything here works on values, not arrays: a 3-vector is a
tuple ``(x, y, z)``, a quaternion ``(w, x, y, z)`` (unit, sign free), a 3x3 rotation a tuple of its
three *columns* (the frame's axes in the world), so nothing is allocated per frame. The conventions
are :mod:`mocap.pipeline.rotations`'s, and each function matches its NumPy counterpart there or in
:mod:`mocap.pipeline.joints` (tests/pipeline/test_kernels.py checks them against each other).

Compiled code is cached on disk (numba's cache, beside this file or in the user's cache folder), so
only the first run after an install pays for compiling.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .rotations import AnyArray

__all__ = [
    "dot", "cross", "add", "sub", "scale", "norm", "unit", "angle",
    "qmul", "qconj", "qrot", "qnormalize", "q_from_axis_angle", "q_to_m", "m_to_q",
    "mv", "mtv", "mm", "mtm", "axes_frame",
    "euler_split", "joint_spec", "bone_angles", "bone_compose", "split_clip_kernel", "compose_clip_kernel", "forward_kinematics_kernel", "end_sites_kernel", "world_points_kernel",
    "horizontal_speed_kernel", "planted_kernel", "percentile_kernel",
]

_JIT = {"cache": True, "nogil": True, "fastmath": False}


# ----------------------------------------------------------------------------------------- vectors
@njit(**_JIT)
def dot(a, b):  # type: ignore[no-untyped-def]
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(**_JIT)
def cross(a, b):  # type: ignore[no-untyped-def]
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(**_JIT)
def add(a, b):  # type: ignore[no-untyped-def]
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(**_JIT)
def sub(a, b):  # type: ignore[no-untyped-def]
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(**_JIT)
def scale(a, s):  # type: ignore[no-untyped-def]
    return (a[0] * s, a[1] * s, a[2] * s)


@njit(**_JIT)
def norm(a):  # type: ignore[no-untyped-def]
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit(**_JIT)
def unit(a):  # type: ignore[no-untyped-def]
    """``a`` scaled to unit length (a zero vector stays zero), as geometry.unit."""
    n = max(norm(a), 1e-12)
    return (a[0] / n, a[1] / n, a[2] / n)


@njit(**_JIT)
def angle(a, b):  # type: ignore[no-untyped-def]
    """The angle (radians) between two directions."""
    c = dot(unit(a), unit(b))
    return math.acos(min(1.0, max(-1.0, c)))


# ------------------------------------------------------------------------------------- quaternions
@njit(**_JIT)
def qmul(a, b):  # type: ignore[no-untyped-def]
    """Hamilton product ``a * b`` (``b`` first, then ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(**_JIT)
def qconj(q):  # type: ignore[no-untyped-def]
    return (q[0], -q[1], -q[2], -q[3])


@njit(**_JIT)
def qrot(q, v):  # type: ignore[no-untyped-def]
    """``v`` rotated by ``q``."""
    u = (q[1], q[2], q[3])
    t = scale(cross(u, v), 2.0)
    return add(add(v, scale(t, q[0])), cross(u, t))


@njit(**_JIT)
def qnormalize(q):  # type: ignore[no-untyped-def]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@njit(**_JIT)
def q_from_axis_angle(axis, a):  # type: ignore[no-untyped-def]
    h = 0.5 * a
    s = math.sin(h)
    return (math.cos(h), axis[0] * s, axis[1] * s, axis[2] * s)


@njit(**_JIT)
def q_to_m(q):  # type: ignore[no-untyped-def]
    """The rotation matrix of ``q``, as its three columns."""
    w, x, y, z = q
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        (2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


@njit(**_JIT)
def m_to_q(m):  # type: ignore[no-untyped-def]
    """The unit quaternion (w >= 0) of a rotation matrix (columns), by Shepperd's method."""
    m00, m10, m20 = m[0]
    m01, m11, m21 = m[1]
    m02, m12, m22 = m[2]
    trace = m00 + m11 + m22
    w = 0.5 * math.sqrt(max(1.0 + trace, 0.0))
    if w >= 0.5:
        d = 0.25 / w
        q = (w, (m21 - m12) * d, (m02 - m20) * d, (m10 - m01) * d)
    else:
        l0 = 1.0 + m00 + m11 + m22
        l1 = 1.0 + m00 - m11 - m22
        l2 = 1.0 - m00 + m11 - m22
        l3 = 1.0 - m00 - m11 + m22
        lead = 0
        best = l0
        if l1 > best:
            lead, best = 1, l1
        if l2 > best:
            lead, best = 2, l2
        if l3 > best:
            lead, best = 3, l3
        top = 0.5 * math.sqrt(max(best, 0.0))
        s = 0.25 / top
        wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
        xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
        if lead == 0:
            q = (top, wx * s, wy * s, wz * s)
        elif lead == 1:
            q = (wx * s, top, xy * s, xz * s)
        elif lead == 2:
            q = (wy * s, xy * s, top, yz * s)
        else:
            q = (wz * s, xz * s, yz * s, top)
    q = qnormalize(q)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


# -------------------------------------------------------------------------------------- matrices
@njit(**_JIT)
def mv(m, v):  # type: ignore[no-untyped-def]
    """``M v``."""
    return add(add(scale(m[0], v[0]), scale(m[1], v[1])), scale(m[2], v[2]))


@njit(**_JIT)
def mtv(m, v):  # type: ignore[no-untyped-def]
    """``M^T v``."""
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


@njit(**_JIT)
def mm(a, b):  # type: ignore[no-untyped-def]
    """``A B``."""
    return (mv(a, b[0]), mv(a, b[1]), mv(a, b[2]))


@njit(**_JIT)
def mtm(a, b):  # type: ignore[no-untyped-def]
    """``A^T B``."""
    return (mtv(a, b[0]), mtv(a, b[1]), mtv(a, b[2]))


@njit(**_JIT)
def mmt(a, b):  # type: ignore[no-untyped-def]
    """``A B^T``."""
    # columns of B^T are the rows of B: row r of B = (b[0][r], b[1][r], b[2][r])
    return (
        mv(a, (b[0][0], b[1][0], b[2][0])),
        mv(a, (b[0][1], b[1][1], b[2][1])),
        mv(a, (b[0][2], b[1][2], b[2][2])),
    )


@njit(**_JIT)
def axes_frame(primary, secondary):  # type: ignore[no-untyped-def]
    """The rotation whose columns are (primary, secondary made orthogonal, their cross), as
    geometry.axes_frame (a secondary along the primary: any perpendicular)."""
    x = unit(primary)
    z = cross(x, secondary)
    if norm(z) < 1e-9:
        spare = (1.0, 0.0, 0.0) if abs(x[0]) < 0.9 else (0.0, 1.0, 0.0)
        z = cross(x, spare)
    z = unit(z)
    y = cross(z, x)
    return (x, y, z)


# ---------------------------------------------------------------------------------- joint angles
@njit(**_JIT)
def _wrap(a):  # type: ignore[no-untyped-def]
    """``a`` (within a turn of (-pi, pi]) in (-pi, pi]."""
    if a > math.pi:
        return a - 2.0 * math.pi
    if a <= -math.pi:
        return a + 2.0 * math.pi
    return a


@njit(**_JIT)
def _entry(m, r, c):  # type: ignore[no-untyped-def]
    return m[c][r]


@njit(**_JIT)
def euler_split(q, i, j, k):  # type: ignore[no-untyped-def]
    """Intrinsic Euler angles about axes ``i, j, k`` (0 X, 1 Y, 2 Z) of ``q``, the middle one in
    [-pi/2, pi/2], as rotations.to_euler without the unwrapping."""
    m = q_to_m(q)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    cos_middle = math.hypot(_entry(m, i, i), _entry(m, i, j))
    if cos_middle < 1e-9:  # gimbal lock: the third angle is 0
        middle = math.atan2(sign * _entry(m, i, k), cos_middle)
        first = math.atan2(sign * _entry(m, k, j), _entry(m, j, j))
        return (first, middle, 0.0)
    return (
        math.atan2(-sign * _entry(m, j, k), _entry(m, k, k)),
        math.atan2(sign * _entry(m, i, k), cos_middle),
        math.atan2(-sign * _entry(m, i, j), _entry(m, i, i)),
    )


@njit(**_JIT)
def _outside(a, low, high):  # type: ignore[no-untyped-def]
    total = 0.0
    for n in range(3):
        total += max(a[n] - high[n], 0.0) + max(low[n] - a[n], 0.0)
    return total


def joint_spec(axes: AnyArray, lower: AnyArray, upper: AnyArray) -> tuple[AnyArray, AnyArray, AnyArray, AnyArray]:
    """A joint's Euler order, signs and limits in Euler terms, for :func:`bone_angles`, from its
    DOF ``axes`` ``(K, 3)`` (signed coordinate axes, outermost first) and ``lower``/``upper``
    limits ``(K,)``: letters ``(3,)`` (0 X, 1 Y, 2 Z), signs ``(3,)``, low and high ``(3,)`` (a
    universal joint's dropped third angle limited to 0)."""
    letters = np.zeros(3, dtype=np.int64)
    signs = np.ones(3)
    low = np.zeros(3)
    high = np.zeros(3)
    count = len(axes)
    for n in range(count):
        k = int(np.argmax(np.abs(axes[n])))
        letters[n] = k
        signs[n] = 1.0 if axes[n, k] >= 0.0 else -1.0
        a, b = signs[n] * lower[n], signs[n] * upper[n]
        low[n], high[n] = min(a, b), max(a, b)
    if count == 2:
        letters[2] = next(c for c in range(3) if c not in letters[:2])
    if count == 1:
        letters[:] = (int(np.argmax(np.abs(axes[0]))), 0, 0)
    return letters, signs, low, high


@njit(**_JIT)
def bone_angles(q, b, axes, letters, signs, low, high, count):  # type: ignore[no-untyped-def]
    """The ``count[b]`` (1 to 3) DOF angles of bone ``b``'s local rotation ``q``, as a 3-tuple
    (unused entries 0): joints.split_angles with ``limits``. Of the two Euler solutions the one
    nearer the limits is taken. The rig's joint tables: ``axes`` ``(B, 3, 3)`` (a hinge's axis
    first), ``letters``, ``signs``, ``low``, ``high`` ``(B, 3)`` from :func:`joint_spec`,
    ``count`` ``(B,)``; they are read in place, since a frame loop that sliced them per bone paid
    for every slice (a quarter of the map stage's projection)."""
    return _angles(q, (axes[b, 0, 0], axes[b, 0, 1], axes[b, 0, 2]), (letters[b, 0], letters[b, 1], letters[b, 2]), (signs[b, 0], signs[b, 1], signs[b, 2]),
                   (low[b, 0], low[b, 1], low[b, 2]), (high[b, 0], high[b, 1], high[b, 2]), count[b])


@njit(**_JIT)
def _angles(q, axis, letters, signs, low, high, count):  # type: ignore[no-untyped-def]
    if count == 1:
        twist = 2.0 * math.atan2(q[1] * axis[0] + q[2] * axis[1] + q[3] * axis[2], q[0])
        return (_wrap(twist), 0.0, 0.0)  # 2 atan2 lies in (-2 pi, 2 pi]
    first = euler_split(q, letters[0], letters[1], letters[2])  # each in (-pi, pi] already
    e = first
    second = (_wrap(e[0] + math.pi), _wrap(math.pi - e[1]), _wrap(e[2] + math.pi))
    chosen = second if _outside(second, low, high) < _outside(first, low, high) else first
    return (signs[0] * chosen[0], signs[1] * chosen[1], (signs[2] * chosen[2]) if count == 3 else 0.0)


@njit(**_JIT)
def bone_compose(angles, b, axes, count):  # type: ignore[no-untyped-def]
    """The local rotation of DOF ``angles`` (3-tuple) about bone ``b``'s axes ``axes[b]``
    (``(B, 3, 3)``, read in place), outermost first."""
    q = (1.0, 0.0, 0.0, 0.0)
    for n in range(count[b]):
        q = qmul(q, q_from_axis_angle((axes[b, n, 0], axes[b, n, 1], axes[b, n, 2]), angles[n]))
    return q


@njit(**_JIT)
def _unwrapped(raw, column, frames):  # type: ignore[no-untyped-def]
    """``raw[:frames, column]`` made continuous in place, as ``np.unwrap`` does: a step of more
    than half a turn is taken the short way round."""
    correction = 0.0
    previous = raw[0, column]
    for f in range(1, frames):
        value = raw[f, column]
        step = value - previous
        previous = value
        if abs(step) >= math.pi:
            short = (step + math.pi) % (2.0 * math.pi) - math.pi
            if short == -math.pi and step > 0.0:
                short = math.pi
            correction += short - step
        raw[f, column] = value + correction


@njit(**_JIT)
def split_clip_kernel(local, bones, first, count, letters, signs, hinge, out):  # type: ignore[no-untyped-def]
    """joints.split_angles without limits, over a whole clip: ``out`` ``(F, D)`` from local
    rotations ``local`` ``(F, B, 4)``. Per jointed bone ``j``: ``bones[j]`` the bone,
    ``first[j]`` its first DOF, ``count[j]`` its DOFs (1 to 3), ``letters`` and ``signs``
    ``(J, 3)`` its Euler order and axes' signs, ``hinge`` ``(J, 3)`` a hinge's signed axis. A
    hinge's angle is its twist in (-pi, pi]; a ball's or universal joint's Euler angles are
    unwrapped over the frames."""
    frames = local.shape[0]
    raw = np.empty((frames, 3))
    for j in range(bones.shape[0]):
        b, d, n = bones[j], first[j], count[j]
        if n == 1:
            for f in range(frames):
                twist = 2.0 * math.atan2(local[f, b, 1] * hinge[j, 0] + local[f, b, 2] * hinge[j, 1] + local[f, b, 3] * hinge[j, 2], local[f, b, 0])
                out[f, d] = _wrap(twist)
            continue
        for f in range(frames):
            raw[f, 0], raw[f, 1], raw[f, 2] = euler_split((local[f, b, 0], local[f, b, 1], local[f, b, 2], local[f, b, 3]),
                                                          letters[j, 0], letters[j, 1], letters[j, 2])
        for i in range(n):
            if frames > 1:
                _unwrapped(raw, i, frames)
            for f in range(frames):
                out[f, d + i] = signs[j, i] * raw[f, i]


@njit(**_JIT)
def compose_clip_kernel(angles, bones, first, count, axes, out):  # type: ignore[no-untyped-def]
    """joints.compose_angles over a whole clip: ``out[:, bones[j]]`` ``(F, 4)`` from DOF angles
    ``angles`` ``(F, D)``, bone ``j``'s ``count[j]`` DOFs from ``first[j]`` about its axes
    ``axes[j]`` ``(3, 3)``, outermost first (the other bones' rows are left as they are)."""
    for f in range(angles.shape[0]):
        for j in range(bones.shape[0]):
            q = (1.0, 0.0, 0.0, 0.0)
            for n in range(count[j]):
                q = qmul(q, q_from_axis_angle((axes[j, n, 0], axes[j, n, 1], axes[j, n, 2]), angles[f, first[j] + n]))
            b = bones[j]
            out[f, b, 0], out[f, b, 1], out[f, b, 2], out[f, b, 3] = q


# ---------------------------------------------------------------------------- forward kinematics
@njit(**_JIT)
def forward_kinematics_kernel(parents, local_rot, local_pos, world_pos, world_rot):  # type: ignore[no-untyped-def]
    """World positions ``(F, J, 3)`` and rotations ``(F, J, 4)`` into ``world_pos`` and
    ``world_rot`` from local rotations ``(F, J, 4)`` and translations ``(F, J, 3)``; parents come
    before their children."""
    root = local_pos[:, 0]
    for f in range(local_rot.shape[0]):
        _chain_frame(f, parents, local_rot, local_pos, root, world_pos, world_rot)


@njit(**_JIT)
def _chain_frame(f, parents, local_rot, local_pos, root, world_pos, world_rot):  # type: ignore[no-untyped-def]
    """Frame ``f`` of :func:`forward_kinematics_kernel`: the root (joint 0) at ``root[f]``, the
    other joints at ``local_pos`` ``(F, J, 3)`` from their parents, or ``(1, J, 3)`` when every
    frame has the same offsets; ``world_pos`` may hold more rows than joints (the end sites after
    them)."""
    row = f if local_pos.shape[0] > 1 else 0
    for j in range(local_rot.shape[1]):
        q = (local_rot[f, j, 0], local_rot[f, j, 1], local_rot[f, j, 2], local_rot[f, j, 3])
        if j == 0:
            t = (root[f, 0], root[f, 1], root[f, 2])
        else:
            t = (local_pos[row, j, 0], local_pos[row, j, 1], local_pos[row, j, 2])
        p = parents[j]
        if p >= 0:
            pq = (world_rot[f, p, 0], world_rot[f, p, 1], world_rot[f, p, 2], world_rot[f, p, 3])
            t = add((world_pos[f, p, 0], world_pos[f, p, 1], world_pos[f, p, 2]), qrot(pq, t))
            q = qmul(pq, q)
        for c in range(4):
            world_rot[f, j, c] = q[c]
        for c in range(3):
            world_pos[f, j, c] = t[c]


@njit(**_JIT)
def end_sites_kernel(world_pos, world_rot, site_parents, site_offsets, out):  # type: ignore[no-untyped-def]
    """World end-site positions ``(F, E, 3)`` into ``out`` from world joint positions ``(F, J, 3)``
    and rotations ``(F, J, 4)``, each site ``site_offsets`` ``(E, 3)`` from its parent joint."""
    for f in range(world_pos.shape[0]):
        for e in range(site_parents.shape[0]):
            p = site_parents[e]
            q = (world_rot[f, p, 0], world_rot[f, p, 1], world_rot[f, p, 2], world_rot[f, p, 3])
            v = add((world_pos[f, p, 0], world_pos[f, p, 1], world_pos[f, p, 2]), qrot(q, (site_offsets[e, 0], site_offsets[e, 1], site_offsets[e, 2])))
            for c in range(3):
                out[f, e, c] = v[c]


@njit(**_JIT)
def world_points_kernel(parents, local_rot, local_pos, root, site_parents, site_offsets, points, world_rot):  # type: ignore[no-untyped-def]
    """:func:`forward_kinematics_kernel` and :func:`end_sites_kernel` in one pass: world joint
    positions then end sites into ``points`` ``(F, J + E, 3)``, world rotations into
    ``world_rot`` ``(F, J, 4)``; the root at ``root`` ``(F, 3)``, the other joints
    ``local_pos`` ``(F, J, 3)`` or ``(1, J, 3)`` from their parents."""
    joints = local_rot.shape[1]
    for f in range(local_rot.shape[0]):
        _chain_frame(f, parents, local_rot, local_pos, root, points, world_rot)
        for e in range(site_parents.shape[0]):
            p = site_parents[e]
            q = (world_rot[f, p, 0], world_rot[f, p, 1], world_rot[f, p, 2], world_rot[f, p, 3])
            v = add((points[f, p, 0], points[f, p, 1], points[f, p, 2]), qrot(q, (site_offsets[e, 0], site_offsets[e, 1], site_offsets[e, 2])))
            for c in range(3):
                points[f, joints + e, c] = v[c]


@njit(**_JIT)
def horizontal_speed_kernel(points, first, second, frame_time_s, out):  # type: ignore[no-untyped-def]
    """Speed ``(F,)`` into ``out`` of points ``(F, 3)`` over axes ``first`` and ``second`` (the
    horizontal ones), from each frame to the next; frame 0 takes frame 1's (a single frame: 0)."""
    for f in range(1, points.shape[0]):
        a = points[f, first] - points[f - 1, first]
        b = points[f, second] - points[f - 1, second]
        out[f] = math.sqrt(a * a + b * b) / frame_time_s
    out[0] = out[1] if points.shape[0] > 1 else 0.0


@njit(**_JIT)
def percentile_kernel(values, q):  # type: ignore[no-untyped-def]
    """``np.percentile(values, q)`` of values ``(N,)`` (linear interpolation between the order
    statistics it falls between, from the nearer one), by partial sorting."""
    n = values.shape[0]
    at = q / 100.0 * (n - 1)
    lo = int(math.floor(at))
    hi = min(lo + 1, n - 1)
    part = np.partition(values, hi)
    b = part[hi]
    a = part[:hi].max() if hi > lo else b  # what precedes the hi-th is no larger: its largest is the lo-th
    t = at - lo
    diff = b - a
    return b - diff * (1.0 - t) if t >= 0.5 else a + diff * t


@njit(**_JIT)
def planted_kernel(ankle, up, first, second, frame_time_s, speed_limit, height_limit, out):  # type: ignore[no-untyped-def]
    """:func:`mocap.pipeline.contact.planted` into ``out`` ``(F,)``: the ankle ``(F, 3)`` within
    ``height_limit`` of its 5th-percentile height and slower than ``speed_limit`` over axes ``first`` and ``second``."""
    frames = ankle.shape[0]
    low = percentile_kernel(ankle[:, up], 5.0)
    speed = np.empty(frames)
    horizontal_speed_kernel(ankle, first, second, frame_time_s, speed)
    for f in range(frames):
        out[f] = speed[f] < speed_limit and ankle[f, up] < low + height_limit
