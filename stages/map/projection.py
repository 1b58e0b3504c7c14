"""Phase 4 of the retarget: the aimed world rotations projected onto the rig's joints (hinge knees
and elbows, universal ankles and clavicles, ball hips and shoulders) and clamped to their limits.

Bones are solved parents first, each against its parent's projected rotation, so that it makes
up in the world for what its parent could not do. Three things keep the result near the source
where a limit cuts in: a limb's upper bone that its joint cannot follow is turned about its own
axis to the twist that leaves the limb's two directions nearest the source's (:func:`_untwist`);
a clavicle or the lower back takes over, about shared axes, what its child cannot reach
(:func:`_share`); and each shin is re-aimed at its ankle from the knee its clamped thigh gives.
Frame after frame, in compiled code.

Shapes: ``F`` frames, ``B`` rig bones; quaternions ``(F, B, 4)`` (w, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mocap.pipeline import kernels as k
from mocap.pipeline import rotations as rot
from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .aims import LIMBS, Aims, _const_m
from .geometry import rig_segments, unit
from .inputs import RetargetInputs
from .legs import Legs, joint_specs

__all__ = ["Projected", "project", "CLAMP_TOLERANCE_RAD"]

#: A joint this close to a limit (radians; 0.06 degrees) is at it, not clamped: where a parent
#: takes over what its child cannot do, the child ends at its limit give or take rounding.
CLAMP_TOLERANCE_RAD = 1e-3
#: The turns about its own axis tried for a limb's upper bone its joint's limits cannot follow.
_TWISTS = np.radians(np.arange(-180.0, 180.0, 7.5))
#: Bones that take over, about shared axes, what their child cannot do within its limits.
_SHARES = {"left_shoulder": "left_upper_arm", "right_shoulder": "right_upper_arm", "hip_to_torso": "torso"}


@dataclass(frozen=True)
class Projected:
    """The rig motion on its joints.

    Attributes:
        local: ``(F, B, 4)`` local rotations, within the joints' limits, scaled to unit length (as
            ``rotations.normalize`` scales them).
        solved: ``(F, B, 4)`` the world rotations they give.
        joint_pos: ``(F, B, 3)`` the joints' world positions (m).
        clamped_frames: rig bone -> frames on which a limit clamped it.
    """

    local: np.ndarray
    solved: np.ndarray
    joint_pos: np.ndarray
    clamped_frames: dict[str, int]


@dataclass(frozen=True)
class _RigJoints:
    """What the projection needs of a rig, worked out once per rig: parents; per bone the hinge
    child it is the upper bone of, the leg it is the shin of, its limb, the child whose excess it
    takes over and which of that child's DOFs each of its own shares; the rest directions and the
    twists tried for each limb's upper bone."""

    parents: np.ndarray
    hinge: np.ndarray
    shin_of: np.ndarray
    limb_of: np.ndarray
    taker: np.ndarray
    pairs: np.ndarray
    rest_dirs: np.ndarray
    twists: np.ndarray


@per_object()
def _rig_joints(rig: Rig) -> _RigJoints:
    index = {b.name: i for i, b in enumerate(rig.bones)}
    bones = len(rig.bones)
    specs = joint_specs(rig)
    hinge = np.full(bones, -1, dtype=np.int64)
    shin_of = np.full(bones, -1, dtype=np.int64)
    limb_of = np.full(bones, -1, dtype=np.int64)
    for n, (upper, lower) in enumerate(LIMBS):
        limb_of[index[upper]] = limb_of[index[lower]] = n
        if specs.count[index[upper]] > 1 and specs.count[index[lower]] == 1:
            hinge[index[upper]] = index[lower]
        if upper.endswith("leg"):
            shin_of[index[lower]] = 0 if upper.startswith("left") else 1
    taker = np.full(bones, -1, dtype=np.int64)
    pairs = np.full((bones, 3), -1, dtype=np.int64)
    for bone, child in _SHARES.items():
        i, c = index[bone], index[child]
        taker[i] = c
        for j in range(specs.count[i]):
            for m in range(specs.count[c]):
                if np.allclose(specs.axes[i, j], specs.axes[c, m]):
                    pairs[i, j] = m
    rest = rig_segments(rig)
    rest_dirs = np.array([rest[b.name][1] - rest[b.name][0] for b in rig.bones])
    return _RigJoints(
        parents=np.array([-1 if b.parent is None else index[b.parent] for b in rig.bones], dtype=np.int64),
        hinge=hinge, shin_of=shin_of, limb_of=limb_of, taker=taker, pairs=pairs, rest_dirs=rest_dirs,
        twists=_twist_turns(rest_dirs, hinge),
    )


def project(inputs: RetargetInputs, aims: Aims, legs: Legs) -> Projected:
    """The legs' world rotations, with the root and the ankles the legs reach for, on the rig's
    joints (see the module docstring)."""
    rig = inputs.rig
    bones = len(rig.bones)
    specs = joint_specs(rig)
    joints = _rig_joints(rig)
    world_q = np.empty((inputs.frames, bones, 4))
    local = np.empty((inputs.frames, bones, 4))
    solved = np.empty((inputs.frames, bones, 4))
    joint_pos = np.empty((inputs.frames, bones, 3))
    clamped = np.zeros(bones, dtype=np.int64)
    _project_frames(legs.world, legs.root, legs.ankles, aims.normals, aims.rest_frames, joints.parents, inputs.offsets, joints.rest_dirs,
                    joints.hinge, joints.shin_of, joints.limb_of, joints.taker, joints.pairs, specs.count, specs.axes, specs.lower, specs.upper,
                    specs.letters, specs.signs, specs.low, specs.high, joints.twists, CLAMP_TOLERANCE_RAD, world_q, local, solved, joint_pos, clamped)
    counts = {rig.bones[i].name: int(clamped[i]) for i in range(bones) if clamped[i]}
    return Projected(local=local, solved=solved, joint_pos=joint_pos, clamped_frames=counts)


def _twist_turns(rest_dirs: np.ndarray, hinge: np.ndarray) -> np.ndarray:
    """``(B, T, 4)`` the turns of :data:`_TWISTS` about each limb's upper bone's rest direction."""
    out = np.zeros((len(rest_dirs), len(_TWISTS), 4))
    for b in np.flatnonzero(hinge >= 0):
        out[b] = rot.from_axis_angle(unit(rest_dirs[b]), _TWISTS)
    return out


@njit(cache=True, nogil=True)
def _q(a, f, b):  # type: ignore[no-untyped-def]
    return (a[f, b, 0], a[f, b, 1], a[f, b, 2], a[f, b, 3])


@njit(cache=True, nogil=True)
def _put_unit(a, f, b, q):  # type: ignore[no-untyped-def]
    """``a[f, b]`` = ``q`` over its length, summed as NumPy sums a row (``rotations.normalize``)."""
    n = math.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])
    for c in range(4):
        a[f, b, c] = q[c] / n


@njit(cache=True, nogil=True)
def _row(a, b):  # type: ignore[no-untyped-def]
    return (a[b, 0], a[b, 1], a[b, 2])


@njit(cache=True, nogil=True)
def _clip(a, lower, upper, b):  # type: ignore[no-untyped-def]
    return (min(max(a[0], lower[b, 0]), upper[b, 0]), min(max(a[1], lower[b, 1]), upper[b, 1]), min(max(a[2], lower[b, 2]), upper[b, 2]))


@njit(cache=True, nogil=True)
def _is_outside(a, lower, upper, b, n, tolerance):  # type: ignore[no-untyped-def]
    for d in range(n):
        if a[d] < lower[b, d] - tolerance or a[d] > upper[b, d] + tolerance:
            return True
    return False


#: Radians of direction error worth one radian of turn from the previous frame, in the untwist.
CONTINUITY = 0.3
#: How far below the best cost so far a twist's lower bound must stay to be passed over: far
#: above the rounding of the bound's terms (and of a gimbal-locked split's), so the choice is the
#: full search's.
_SURE = 1e-6


@njit(cache=True, nogil=True)
def _untwist(local, b, child, target, rest_dirs, twists, tolerance, count, axes, lower, upper, letters, signs, low, high, last, has_last, start):  # type: ignore[no-untyped-def]
    """Bone ``b``'s local rotation turned about its own axis, where its limits cannot take it
    (past them by more than ``tolerance``: a bone its parent put at its limit is at it), to
    the twist whose clamped rotation and best hinge angle of ``child`` leave the two directions
    nearest the source's (``target``: the child's aimed direction in ``b``'s parent's frame),
    counting a turn away from the previous frame's clamped rotation ``last`` (when
    ``has_last``) at :data:`CONTINUITY`: twists far apart can leave the directions about as near,
    and choosing frame by frame flipped a dance's arm half a turn between two frames. Returns the
    rotation and its DOF angles (before clamping).

    The twists are tried from ``start[b]`` on (the one chosen on the frame before; the untwisted
    one when there was nothing to untwist), round the turn: the nearest twist usually wins, and a
    twist whose first direction error and turn from the previous frame already cost as much as
    the best so far cannot win (the other terms are not negative), so its hinge is not solved.
    Ties go to the first twist of :data:`_TWISTS`' order, as a plain pass over them would give:
    the result is the same, twist for twist."""
    n_twists = twists.shape[1]
    a = k.bone_angles(local, b, axes, letters, signs, low, high, count)
    if not _is_outside(a, lower, upper, b, count[b], tolerance):
        start[b] = n_twists // 2
        return local, a
    along = _row(rest_dirs, b)
    along_child = _row(rest_dirs, child)
    h = k.unit((axes[child, 0, 0], axes[child, 0, 1], axes[child, 0, 2]))
    r = k.sub(along_child, k.scale(h, k.dot(along_child, h)))
    wanted = k.qrot(local, along)
    best = local
    best_angles = a
    best_cost = math.inf
    best_t = n_twists
    for i in range(n_twists):
        t = (start[b] + i) % n_twists
        tried = k.qmul(local, (twists[b, t, 0], twists[b, t, 1], twists[b, t, 2], twists[b, t, 3]))
        raw = k.bone_angles(tried, b, axes, letters, signs, low, high, count)
        angles = _clip(raw, lower, upper, b)
        spread = 1e-3 * abs(-math.pi + t * (2.0 * math.pi / n_twists))
        if has_last and count[b] == 3 and best_cost < math.inf:
            # Clamping turns the bone by no more than the angles it cuts (a ball joint's three
            # angles compose the rotation), so the turn from the previous frame is at least
            # the unclamped one's less that: a twist that loses even so is not composed.
            cut = abs(raw[0] - angles[0]) + abs(raw[1] - angles[1]) + abs(raw[2] - angles[2])
            away = 2.0 * math.acos(min(1.0, abs(tried[0] * last[0] + tried[1] * last[1] + tried[2] * last[2] + tried[3] * last[3])))
            if spread + CONTINUITY * max(0.0, away - cut) > best_cost + _SURE:
                continue
        done = k.bone_compose(angles, b, axes, count)
        error = k.angle(k.qrot(done, along), wanted)
        turn = CONTINUITY * 2.0 * math.acos(min(1.0, abs(done[0] * last[0] + done[1] * last[1] + done[2] * last[2] + done[3] * last[3]))) if has_last else 0.0
        bound = error + spread  # the cost below, without the hinge's error: rounding keeps it no larger
        if has_last:
            bound += turn
        if bound > best_cost or (bound == best_cost and t > best_t):
            continue
        seen = k.qrot(k.qconj(done), target)  # the child's target in the clamped bone's frame
        tt = k.sub(seen, k.scale(h, k.dot(seen, h)))
        theta = min(max(math.atan2(k.dot(k.cross(r, tt), h), k.dot(tt, r)), lower[child, 0]), upper[child, 0])
        error += k.angle(k.qrot(k.q_from_axis_angle(h, theta), along_child), seen)
        cost = error + spread
        if has_last:
            cost += turn
        if cost < best_cost or (cost == best_cost and t < best_t):
            best_cost = cost
            best_t = t
            best = tried
            best_angles = raw
    start[b] = best_t
    return best, best_angles


@njit(cache=True, nogil=True)
def _share(angles, composed, b, parent_q, child_target, c, pairs, count, axes, lower, upper, letters, signs, low, high):  # type: ignore[no-untyped-def]
    """Bone ``b``'s DOF angles changed to take over what its child ``c`` cannot reach within its
    limits, about the axes they share (``pairs[b]``: the child's DOF on each of ``b``'s);
    ``composed``: the rotation of ``angles``."""
    out0, out1, out2 = angles[0], angles[1], angles[2]
    for step in range(3):
        bone_q = k.qmul(parent_q, composed if step == 0 else k.bone_compose((out0, out1, out2), b, axes, count))
        child = k.bone_angles(k.qmul(k.qconj(bone_q), child_target), c, axes, letters, signs, low, high, count)
        moved = False
        for j in range(count[b]):
            m = pairs[b, j]
            if m < 0:
                continue
            excess = child[m] - min(max(child[m], lower[c, m]), upper[c, m])
            if excess == 0.0:
                continue
            moved = True
            if j == 0:
                out0 = min(max(out0 + excess, lower[b, 0]), upper[b, 0])
            elif j == 1:
                out1 = min(max(out1 + excess, lower[b, 1]), upper[b, 1])
            else:
                out2 = min(max(out2 + excess, lower[b, 2]), upper[b, 2])
        if not moved:  # the child is within its limits: nothing more to take over
            break
    return (out0, out1, out2)


@njit(cache=True, nogil=True)
def _project_frames(world, root, ankles, normals, rest_frames, parents, offsets, rest_dirs, hinge, shin_of, limb_of, taker, pairs,  # type: ignore[no-untyped-def]
                    count, axes, lower, upper, letters, signs, low, high, twists, tolerance, world_q, local_out, solved, joint_pos, clamped):
    frames, bones = world.shape[0], world.shape[1]
    previous = np.zeros((1, bones, 4))  # each joint's clamped local rotation on the frame before
    start = np.full(bones, twists.shape[1] // 2, dtype=np.int64)  # the twist each untwist tries first
    for f in range(frames):
        for b in range(bones):
            m = ((world[f, b, 0, 0], world[f, b, 1, 0], world[f, b, 2, 0]), (world[f, b, 0, 1], world[f, b, 1, 1], world[f, b, 2, 1]),
                 (world[f, b, 0, 2], world[f, b, 1, 2], world[f, b, 2, 2]))
            q = k.m_to_q(m)
            for c in range(4):
                world_q[f, b, c] = q[c]
        _put_unit(local_out, f, 0, _q(world_q, f, 0))
        for c in range(4):
            solved[f, 0, c] = world_q[f, 0, c]
        for c in range(3):
            joint_pos[f, 0, c] = root[f, c]
        for b in range(1, bones):
            p = parents[b]
            parent_q = _q(solved, f, p)
            pos = k.add((joint_pos[f, p, 0], joint_pos[f, p, 1], joint_pos[f, p, 2]), k.qrot(parent_q, _row(offsets, b)))
            for c in range(3):
                joint_pos[f, b, c] = pos[c]
            target_q = _q(world_q, f, b)
            if shin_of[b] >= 0:  # re-aim the shin from the knee its clamped thigh gives
                side = shin_of[b]
                normal = (normals[f, limb_of[b], 0], normals[f, limb_of[b], 1], normals[f, limb_of[b], 2])
                shin = k.sub((ankles[f, side, 0], ankles[f, side, 1], ankles[f, side, 2]), pos)
                target_q = k.m_to_q(k.mmt(k.axes_frame(shin, normal), _const_m(rest_frames, b)))
                for c in range(4):
                    world_q[f, b, c] = target_q[c]
            loc = k.qmul(k.qconj(parent_q), target_q)
            n = count[b]
            if n == 0:
                loc = (1.0, 0.0, 0.0, 0.0)
            else:
                child = hinge[b]
                if child >= 0:
                    target = k.qrot(k.qconj(parent_q), k.qrot(_q(world_q, f, child), _row(rest_dirs, child)))
                    loc, angles = _untwist(loc, b, child, target, rest_dirs, twists, tolerance, count, axes, lower, upper, letters, signs, low, high,
                                           _q(previous, 0, b), f > 0, start)
                else:
                    angles = k.bone_angles(loc, b, axes, letters, signs, low, high, count)
                if _is_outside(angles, lower, upper, b, n, tolerance):
                    clamped[b] += 1
                angles = _clip(angles, lower, upper, b)
                kept = k.bone_compose(angles, b, axes, count)
                for c in range(4):
                    previous[0, b, c] = kept[c]
                loc = kept
                c_b = taker[b]
                if c_b >= 0:
                    angles = _share(angles, kept, b, parent_q, _q(world_q, f, c_b), c_b, pairs, count, axes, lower, upper, letters, signs, low, high)
                    loc = k.bone_compose(angles, b, axes, count)
            _put_unit(local_out, f, b, loc)
            s = k.qmul(parent_q, loc)
            for c in range(4):
                solved[f, b, c] = s[c]
