"""Phase 3 of the retarget: the root and the legs.

The pelvis first takes over hip flexion and adduction past the thighs' limits (:func:`_tilt`). The
root then puts the middle of the rig's hip joints on the (scaled) middle of the source's; the
whole clip is lifted so the soles stand on the floor where the source's feet are planted, and a
travelling foot clears it. Each leg is solved by two-bone IK, in the source's knee plane, for an
ankle where the source's thigh and shin directions put it, pulled halfway to the source's (scaled)
ankle while the foot is planted: planted feet stay planted and bent legs keep their directions
when the proportions differ. The thighs as solved may cross further under the body than the hips
allow: the pelvis then drops a little more on that side and the legs are solved again (twice; its
forward tilt is not repeated, the lower back would have to bend back past its own limits).

The floor and the clearance are the clip's (NumPy); the frames are solved one by one in compiled
code (:func:`_legs_frames`).

Shapes: ``F`` frames, ``B`` rig bones; world rotations ``(F, B, 3, 3)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mocap.pipeline import kernels as k
from mocap.pipeline.contact import percentile
from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .aims import Aims, _get_m, _set_m
from .feet import sole_height
from .inputs import RetargetInputs

__all__ = ["Legs", "place_legs", "two_bone", "joint_specs", "PLANTED_FOLLOW", "SWING_CLEARANCE_M"]

#: How far a planted foot's leg follows the source's thigh and shin directions rather than the
#: source's ankle position (0: the ankle, 1: the directions).
PLANTED_FOLLOW = 0.5
#: How high a travelling foot's sole stays above the floor (m).
SWING_CLEARANCE_M = 0.02


@dataclass(frozen=True)
class Legs:
    """The root and the legs placed.

    Attributes:
        root: ``(F, 3)`` the root's position (m).
        ankles: ``(F, 2, 3)`` the ankle each leg (left, right) reaches for.
        world: ``(F, B, 3, 3)`` the bones' world rotations, the pelvis turned and the legs solved.
    """

    root: np.ndarray
    ankles: np.ndarray
    world: np.ndarray


@dataclass(frozen=True)
class JointSpecs:
    """Every rig bone's joint, for the compiled kernels: ``count`` ``(B,)`` DOFs, ``axes``
    ``(B, 3, 3)``, ``lower``/``upper`` ``(B, 3)`` (DOF angles), and from
    :func:`mocap.pipeline.kernels.joint_spec`: ``letters``, ``signs``, ``low``, ``high``."""

    count: np.ndarray
    axes: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    letters: np.ndarray
    signs: np.ndarray
    low: np.ndarray
    high: np.ndarray


@per_object()
def joint_specs(rig: Rig) -> JointSpecs:
    """The rig's joints as :class:`JointSpecs` (worked out once per rig)."""
    bones = len(rig.bones)
    out = JointSpecs(count=np.zeros(bones, dtype=np.int64), axes=np.zeros((bones, 3, 3)), lower=np.zeros((bones, 3)), upper=np.zeros((bones, 3)),
                     letters=np.zeros((bones, 3), dtype=np.int64), signs=np.ones((bones, 3)), low=np.zeros((bones, 3)), high=np.zeros((bones, 3)))
    for i, bone in enumerate(rig.bones):
        count = len(bone.dofs)
        out.count[i] = count
        if not count:
            continue
        axes = np.array([d.axis for d in bone.dofs], dtype=np.float64)
        lower, upper = np.array([d.lower for d in bone.dofs]), np.array([d.upper for d in bone.dofs])
        out.axes[i, :count], out.lower[i, :count], out.upper[i, :count] = axes, lower, upper
        out.letters[i], out.signs[i], out.low[i], out.high[i] = k.joint_spec(axes, lower, upper)
    return out


def place_legs(inputs: RetargetInputs, aims: Aims) -> Legs:
    """The pelvis turned, the root and the legs, from the aimed rotations (see the module docstring)."""
    index, offsets, src, rig = inputs.index, inputs.offsets, inputs.source, inputs.rig
    dt = inputs.frame_time_s
    world = aims.world.copy()
    ankles = np.empty((inputs.frames, 2, 3))
    lowest = {}
    for n, side in enumerate(("left", "right")):
        ankles[:, n] = src[f"{side}_foot"][0] * inputs.ratio
        lowest[side] = sole_height(rig, side, ankles[:, n], world[:, index[f"{side}_foot"]])
    # The floor: where the soles are on the frames the source's feet are planted (their median),
    # else the clip's lowest 2 %.
    stance = np.concatenate([lowest[side][inputs.planted[side]] for side in lowest])
    floor = np.minimum(lowest["left"], lowest["right"])
    lift = -float(np.median(stance)) if stance.size >= 5 else -percentile(floor, 2.0)
    # A foot moving over the floor clears it (SWING_CLEARANCE_M at a walking foot's speed): a
    # foot that skims the floor while it travels is a sliding foot in physics, and the friction
    # that stops it stops the body. A foot still through the floor is raised too.
    # The ankle the legs reach for: where the source's thigh and shin directions put it on the
    # rig's legs, and on planted frames halfway to where the (scaled) source's ankle is. With
    # other leg proportions the two differ most where the knee bends most (a kneel, a squat):
    # aiming at the source's ankle alone bent the rig's thigh 30 degrees off the source's there,
    # aiming at its directions alone let planted feet slide.
    legs = _leg_bones(rig)
    follow = np.empty((inputs.frames, 2))
    directions = np.zeros((inputs.frames, 2, 2, 3))
    src_hips = np.empty((inputs.frames, 3))
    _leg_targets(ankles, np.stack((lowest["left"], lowest["right"])), lift, dt, np.stack((inputs.eased["left"], inputs.eased["right"])),
                 inputs.starts, inputs.ends, inputs.has_direction, legs, inputs.ratio, follow, directions, src_hips)
    rig_hips = 0.5 * (offsets[index["left_upper_leg"]] + offsets[index["right_upper_leg"]])
    rest_frames = aims.rest_frames[legs[:, :2]]
    specs = joint_specs(rig)
    root = np.empty((inputs.frames, 3))
    _legs_frames(world, aims.normals[:, 2:4], ankles, follow, directions, src_hips, rig_hips, lift, legs, index["hip"], offsets, rest_frames,
                 specs.count, specs.axes, specs.lower, specs.upper, specs.letters, specs.signs, specs.low, specs.high, root)
    return Legs(root=root, ankles=ankles, world=world)


@per_object()
def _leg_bones(rig: Rig) -> np.ndarray:
    """``(2, 3)`` the upper leg, lower leg and foot of the left and the right leg."""
    index = {b.name: i for i, b in enumerate(rig.bones)}
    return np.array([[index[f"{s}_upper_leg"], index[f"{s}_lower_leg"], index[f"{s}_foot"]] for s in ("left", "right")], dtype=np.int64)


@njit(cache=True, nogil=True)
def _leg_targets(ankles, lowest, lift, frame_time_s, eased, starts, ends, has_direction, legs, ratio, follow, directions, src_hips):  # type: ignore[no-untyped-def]
    """The clip's leg targets, in place: ``ankles`` ``(F, 2, 3)`` lifted by ``lift`` and, where a
    sole (``lowest`` ``(2, F)``, before the lift) would be under its swing clearance, raised to
    it; how far each leg follows the source's directions (``follow`` ``(F, 2)``, -1 for a leg
    without them), those directions made unit (``directions`` ``(F, 2, 2, 3)``), and the middle
    of the source's (scaled) hip joints (``src_hips`` ``(F, 3)``)."""
    frames = ankles.shape[0]
    speed = np.empty(frames)
    clearance = np.empty(frames)
    for n in range(2):
        k.horizontal_speed_kernel(ankles[:, n], 0, 2, frame_time_s, speed)  # contact.horizontal_speed
        for f in range(frames):
            clearance[f] = SWING_CLEARANCE_M * min(max((speed[f] - 0.3) / 0.5, 0.0), 1.0)
        for f in range(frames):  # a running mean over 7 frames, the ends held
            total = 0.0
            for j in range(-3, 4):
                total += clearance[min(max(f + j, 0), frames - 1)] * (1.0 / 7.0)
            ankles[f, n, 1] += lift
            ankles[f, n, 1] -= min(0.0, lowest[n, f] + lift - total)
        upper, lower = legs[n, 0], legs[n, 1]
        follows = has_direction[upper] and has_direction[lower]
        for f in range(frames):
            follow[f, n] = 1.0 - (1.0 - PLANTED_FOLLOW) * eased[n, f] if follows else -1.0
        for m in range(2):
            b = legs[n, m]
            if not has_direction[b]:
                continue
            for f in range(frames):
                d = (ends[f, b, 0] - starts[f, b, 0], ends[f, b, 1] - starts[f, b, 1], ends[f, b, 2] - starts[f, b, 2])
                size = max(math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), 1e-12)
                for c in range(3):
                    directions[f, n, m, c] = d[c] / size
    for f in range(frames):
        for c in range(3):
            src_hips[f, c] = 0.5 * (starts[f, legs[0, 0], c] + starts[f, legs[1, 0], c]) * ratio


def two_bone(hip: np.ndarray, ankle: np.ndarray, normal: np.ndarray, l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and shin directions ``(3,)`` that put the ankle at ``ankle`` from the hip joint at
    ``hip``, bending about ``normal`` (legs of ``l1`` and ``l2`` m)."""
    thigh, shin = _two_bone(tuple(hip), tuple(ankle), tuple(normal), l1, l2)
    return np.array(thigh), np.array(shin)


@njit(cache=True, nogil=True)
def _two_bone(hip, ankle, normal, l1, l2):  # type: ignore[no-untyped-def]
    reach = k.sub(ankle, hip)
    d = min(max(k.norm(reach), abs(l1 - l2) + 1e-4), (l1 + l2) * (1.0 - 1e-4))
    h = k.unit(reach)
    n = k.unit(k.sub(normal, k.scale(h, k.dot(normal, h))))
    cos_a = min(1.0, max(-1.0, (l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d)))
    a = np.arccos(cos_a)
    # Rotate h by -a about n (Rodrigues; n is orthogonal to h).
    thigh = k.add(k.scale(h, np.cos(-a)), k.scale(k.cross(n, h), np.sin(-a)))
    knee = k.add(hip, k.scale(thigh, l1))
    shin = k.unit(k.sub(k.add(hip, k.scale(h, d)), knee))
    return thigh, shin


@njit(cache=True, nogil=True)
def _tilt(world, f, hip, thighs, dof, count, axes, lower, upper, letters, signs, low, high):  # type: ignore[no-untyped-def]
    """Turn the pelvis on frame ``f`` about the thighs' DOF ``dof`` by what the thigh furthest
    past its limit there exceeds; whether it turned."""
    reference = (axes[thighs[0], dof, 0], axes[thighs[0], dof, 1], axes[thighs[0], dof, 2])
    pelvis = _get_m(world, f, hip)
    excess = 0.0
    for t in range(2):
        b = thighs[t]
        local = k.m_to_q(k.mtm(pelvis, _get_m(world, f, b)))
        a = k.bone_angles(local, b, axes, letters, signs, low, high, count)
        over = (max(a[dof] - upper[b, dof], 0.0) + min(a[dof] - lower[b, dof], 0.0)) * (
            axes[b, dof, 0] * reference[0] + axes[b, dof, 1] * reference[1] + axes[b, dof, 2] * reference[2])
        if abs(over) > abs(excess):
            excess = over
    if excess != 0.0:
        _set_m(world, f, hip, k.mm(pelvis, k.q_to_m(k.q_from_axis_angle(reference, excess))))
        return True
    return False


@njit(cache=True, nogil=True)
def _legs_frames(world, normals, ankles, follow, directions, src_hips, rig_hips, lift, legs, hip, offsets, rest_frames,  # type: ignore[no-untyped-def]
                 count, axes, lower, upper, letters, signs, low, high, root):
    """Per frame: the pelvis tilted, the root, the legs solved (then twice more, sideways tilt only).
    ``ankles`` ``(F, 2, 3)`` comes in as the scaled source ankles on the floor and leaves as the
    ankles reached for; ``follow`` ``(F, 2)``: how far toward the directions (-1: not at all)."""
    frames = world.shape[0]
    thighs = (legs[0, 0], legs[1, 0])
    reached = np.empty((2, 3))
    for f in range(frames):
        base = ((ankles[f, 0, 0], ankles[f, 0, 1], ankles[f, 0, 2]), (ankles[f, 1, 0], ankles[f, 1, 1], ankles[f, 1, 2]))
        for rounds in range(3):
            if rounds == 0:
                _tilt(world, f, hip, thighs, 0, count, axes, lower, upper, letters, signs, low, high)
            tilted = _tilt(world, f, hip, thighs, 2, count, axes, lower, upper, letters, signs, low, high)
            if rounds > 0 and not tilted:
                break  # the pelvis did not move: the legs stand as they were solved
            pelvis = _get_m(world, f, hip)
            r = k.sub((src_hips[f, 0], src_hips[f, 1] + lift, src_hips[f, 2]), k.mv(pelvis, (rig_hips[0], rig_hips[1], rig_hips[2])))
            for n in range(2):
                up_b, low_b = legs[n, 0], legs[n, 1]
                hip_joint = k.add(r, k.mv(pelvis, (offsets[up_b, 0], offsets[up_b, 1], offsets[up_b, 2])))
                l1 = k.norm((offsets[low_b, 0], offsets[low_b, 1], offsets[low_b, 2]))
                l2 = k.norm((offsets[legs[n, 2], 0], offsets[legs[n, 2], 1], offsets[legs[n, 2], 2]))
                ankle = base[n]
                w = follow[f, n]
                if w >= 0.0:
                    reach = k.add(k.add(hip_joint, k.scale((directions[f, n, 0, 0], directions[f, n, 0, 1], directions[f, n, 0, 2]), l1)),
                                  k.scale((directions[f, n, 1, 0], directions[f, n, 1, 1], directions[f, n, 1, 2]), l2))
                    ankle = k.add(ankle, k.scale(k.sub(reach, ankle), w))
                normal = (normals[f, n, 0], normals[f, n, 1], normals[f, n, 2])
                thigh, shin = _two_bone(hip_joint, ankle, normal, l1, l2)
                _set_m(world, f, up_b, k.mmt(k.axes_frame(thigh, normal), _get_m(rest_frames, n, 0)))
                _set_m(world, f, low_b, k.mmt(k.axes_frame(shin, normal), _get_m(rest_frames, n, 1)))
                for c in range(3):
                    reached[n, c] = ankle[c]
            for c in range(3):
                root[f, c] = r[c]
        for n in range(2):
            for c in range(3):
                ankles[f, n, c] = reached[n, c]
