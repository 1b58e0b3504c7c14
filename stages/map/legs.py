"""Phase 3 of the retarget: the root and the legs.

The pelvis first takes over hip flexion and adduction past the thighs' limits
(:func:`tilt_pelvis`). The root then puts the middle of the rig's hip joints on the (scaled)
middle of the source's; the whole clip is lifted so the soles stand on the floor where the
source's feet are planted, and a travelling foot clears it. Each leg is solved by two-bone IK, in
the source's knee plane, for an ankle where the source's thigh and shin directions put it, pulled
halfway to the source's (scaled) ankle while the foot is planted: planted feet stay planted and
bent legs keep their directions when the proportions differ.

Shapes: ``F`` frames, ``B`` rig bones; world rotations ``(F, B, 3, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.contact import horizontal_speed
from mocap.pipeline.joints import split_angles
from mocap.pipeline.rig import Rig

from .feet import sole_height
from .geometry import axes_frame, bend_reference, unit
from .inputs import RetargetInputs

__all__ = ["Legs", "tilt_pelvis", "place_legs", "two_bone", "PLANTED_FOLLOW", "SWING_CLEARANCE_M"]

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
        ankles: side -> ``(F, 3)`` the ankle each leg reaches for.
        world: ``(F, B, 3, 3)`` the bones' world rotations, the legs solved.
    """

    root: np.ndarray
    ankles: dict[str, np.ndarray]
    world: np.ndarray


def tilt_pelvis(rig: Rig, world: np.ndarray, index: dict[str, int], *, dofs: tuple[int, ...] = (0, 2)) -> np.ndarray:
    """The pelvis world rotations ``(F, 3, 3)``, turned to take over hip flexion and adduction
    past their limits (``dofs``: which of the thighs' DOFs, by position).

    A trunk folded onto the thighs (mocapbank's sit-to-stand: about 145 degrees between them,
    Table II's hip allows 1.9 rad) cannot be a hip angle alone; a person tilts the pelvis. So does
    a runner whose stance thigh crosses under the body past the hip's 0.25 rad of adduction: the
    pelvis drops on the other side. The pelvis turns about the thighs' flexion axis (their first),
    then their adduction axis (their last), by what the thigh furthest past its limit exceeds, so
    both come back within range, and the lower back, solved against the turned pelvis, bends the
    other way to keep the trunk where the source has it.
    """
    hip = world[:, index["hip"]]
    bones = [rig.bone(f"{side}_upper_leg") for side in ("left", "right")]
    if any(len(b.dofs) != 3 for b in bones):
        return hip
    axes = [np.array([d.axis for d in b.dofs], dtype=np.float64) for b in bones]
    limits = [(np.array([d.lower for d in b.dofs]), np.array([d.upper for d in b.dofs])) for b in bones]
    zeros = np.zeros(3, dtype=int)
    for k in dofs:
        reference = axes[0][k]
        excess = np.zeros(len(hip))
        for bone, axis, (low, high) in zip(bones, axes, limits):
            local = rot.from_matrix(np.swapaxes(hip, -1, -2) @ world[:, index[bone.name]])
            angles = split_angles(local[:, None], zeros, axis, limits=(low, high))
            over = (np.maximum(angles[:, k] - high[k], 0.0) + np.minimum(angles[:, k] - low[k], 0.0)) * float(axis[k] @ reference)
            excess = np.where(np.abs(over) > np.abs(excess), over, excess)
        if np.any(excess):
            hip = hip @ rot.to_matrix(rot.from_axis_angle(reference, excess))
    return hip


def place_legs(inputs: RetargetInputs, world: np.ndarray, normals: dict[str, np.ndarray]) -> Legs:
    """The root and the legs for aimed world rotations ``world`` (see the module docstring)."""
    index, offsets, src, rig = inputs.index, inputs.offsets, inputs.source, inputs.rig
    world = world.copy()
    dt = inputs.frame_time_s
    src_hips = 0.5 * (src["left_upper_leg"][0] + src["right_upper_leg"][0])
    rig_hips = 0.5 * (offsets[index["left_upper_leg"]] + offsets[index["right_upper_leg"]])
    root = src_hips * inputs.ratio - np.einsum("fij,j->fi", world[:, index["hip"]], rig_hips)
    ankles = {side: src[f"{side}_foot"][0] * inputs.ratio for side in ("left", "right")}
    lowest = {side: sole_height(rig, side, ankles[side], world[:, index[f"{side}_foot"]]) for side in ankles}
    # The floor: where the soles are on the frames the source's feet are planted (their median),
    # else the clip's lowest 2 %.
    stance = np.concatenate([lowest[side][inputs.planted[side]] for side in ankles])
    floor = np.minimum(lowest["left"], lowest["right"])
    lift = -float(np.median(stance)) if stance.size >= 5 else -float(np.percentile(floor, 2.0))
    root = root + np.array([0.0, lift, 0.0])
    for side in ankles:
        ankles[side] = ankles[side] + np.array([0.0, lift, 0.0])
        # A foot moving over the floor clears it (SWING_CLEARANCE_M at a walking foot's speed):
        # a foot that skims the floor while it travels is a sliding foot in physics, and the
        # friction that stops it stops the body. A foot still through the floor is raised too.
        clearance = SWING_CLEARANCE_M * np.clip((horizontal_speed(ankles[side], dt) - 0.3) / 0.5, 0.0, 1.0)
        clearance = np.convolve(np.pad(clearance, 3, mode="edge"), np.ones(7) / 7.0, mode="valid")
        below = np.minimum(0.0, lowest[side] + lift - clearance)
        ankles[side][:, 1] -= below
    for side in ("left", "right"):
        upper, lower = f"{side}_upper_leg", f"{side}_lower_leg"
        hip_joint = root + np.einsum("fij,j->fi", world[:, index["hip"]], offsets[index[upper]])
        l1 = float(np.linalg.norm(offsets[index[lower]]))
        l2 = float(np.linalg.norm(offsets[index[f"{side}_foot"]]))
        # The ankle the legs reach for: where the source's thigh and shin directions put it on the
        # rig's legs, and on planted frames halfway to where the (scaled) source's ankle is. With
        # other leg proportions the two differ most where the knee bends most (a kneel, a squat):
        # aiming at the source's ankle alone bent the rig's thigh 30 degrees off the source's there,
        # aiming at its directions alone let planted feet slide.
        u, l = inputs.direction(upper), inputs.direction(lower)
        if u is not None and l is not None:
            follow = hip_joint + l1 * unit(u) + l2 * unit(l)
            w = 1.0 - (1.0 - PLANTED_FOLLOW) * inputs.eased_planted(side)
            ankles[side] = ankles[side] + w[:, None] * (follow - ankles[side])
        thigh, shin = two_bone(hip_joint, ankles[side], normals[upper], l1, l2)
        n_rest = bend_reference(rig, inputs.rest, upper, lower)
        world[:, index[upper]] = axes_frame(thigh, normals[upper]) @ axes_frame(inputs.rest_direction(upper), n_rest).T
        world[:, index[lower]] = axes_frame(shin, normals[upper]) @ axes_frame(inputs.rest_direction(lower), n_rest).T
    return Legs(root=root, ankles=ankles, world=world)


def two_bone(hip: np.ndarray, ankle: np.ndarray, normal: np.ndarray, l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and shin directions ``(F, 3)`` that put the ankle at ``ankle``, bending about ``normal``."""
    reach = ankle - hip
    d = np.linalg.norm(reach, axis=-1)
    d = np.clip(d, abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-4))
    h = unit(reach)
    n = unit(normal - np.sum(normal * h, axis=-1, keepdims=True) * h)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d), -1.0, 1.0)
    a = np.arccos(cos_a)
    # Rotate h by -a about n (Rodrigues; n is orthogonal to h).
    thigh = h * np.cos(-a)[:, None] + np.cross(n, h) * np.sin(-a)[:, None]
    knee = hip + l1 * thigh
    shin = unit(hip + h * d[:, None] - knee)
    return thigh, shin
