"""Phase 4 of the retarget: the aimed world rotations projected onto the rig's joints (hinge knees
and elbows, universal ankles and clavicles, ball hips and shoulders) and clamped to their limits.

Bones are solved parents first, each against its parent's projected rotation, so that it makes
up in the world for what its parent could not do. Three things keep the result near the source
where a limit cuts in: a limb's upper bone that its joint cannot follow is turned about its own
axis to the twist that leaves the limb's two directions nearest the source's (:func:`untwist`);
a clavicle or the lower back takes over, about shared axes, what its child cannot reach
(:func:`share`); and each shin is re-aimed at its ankle from the knee its clamped thigh gives.

Shapes: ``F`` frames, ``B`` rig bones; quaternions ``(F, B, 4)`` (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.joints import compose_angles, split_angles

from .aims import LIMBS
from .geometry import angle, axes_frame, bend_reference, unit
from .inputs import RetargetInputs

__all__ = ["Projected", "project", "untwist", "share", "Hinge", "CLAMP_TOLERANCE_RAD"]

#: A joint this close to a limit (radians; 0.06 degrees) is at it, not clamped: where a parent
#: takes over what its child cannot do, the child ends at its limit give or take rounding.
CLAMP_TOLERANCE_RAD = 1e-3
#: The turns about its own axis tried for a limb's upper bone its joint's limits cannot follow.
_TWISTS = np.radians(np.arange(-180.0, 180.0, 7.5))
#: Bones that take over, about shared axes, what their child cannot do within its limits.
_SHARES = {"left_shoulder": "left_upper_arm", "right_shoulder": "right_upper_arm", "hip_to_torso": "torso"}
_LOWER = dict(LIMBS)


@dataclass(frozen=True)
class Projected:
    """The rig motion on its joints.

    Attributes:
        local: ``(F, B, 4)`` local rotations, within the joints' limits.
        solved: ``(F, B, 4)`` the world rotations they give.
        joint_pos: ``(F, B, 3)`` the joints' world positions (m).
        clamped_frames: rig bone -> frames on which a limit clamped it.
    """

    local: np.ndarray
    solved: np.ndarray
    joint_pos: np.ndarray
    clamped_frames: dict[str, int]


@dataclass(frozen=True)
class Hinge:
    """A limb's lower bone as :func:`untwist` sees it: its target direction ``(F, 3)`` in the
    upper bone's parent's frame, its rest direction, its hinge axis and the hinge's limits."""

    target: np.ndarray
    along: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


def _compose(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    return compose_angles(angles, np.zeros(len(axes), dtype=int), axes, 1)[:, 0]


def project(inputs: RetargetInputs, world: np.ndarray, root: np.ndarray, ankles: dict[str, np.ndarray], normals: dict[str, np.ndarray]) -> Projected:
    """The world rotations ``world`` ``(F, B, 3, 3)``, with the root at ``root`` ``(F, 3)`` and
    the legs reaching for ``ankles``, on the rig's joints (see the module docstring)."""
    rig, index, offsets = inputs.rig, inputs.index, inputs.offsets
    frames = inputs.frames
    world_q = rot.from_matrix(world)
    dof_bone = np.array([i for i, b in enumerate(rig.bones) for _ in b.dofs], dtype=int)
    dof_axes = np.array([d.axis for b in rig.bones for d in b.dofs], dtype=np.float64).reshape(-1, 3)
    lower_lim = np.array([d.lower for b in rig.bones for d in b.dofs])
    upper_lim = np.array([d.upper for b in rig.bones for d in b.dofs])
    projected = np.empty_like(world_q)
    solved = np.empty_like(world_q)
    projected[:, 0] = solved[:, 0] = world_q[:, 0]
    clamped: dict[str, int] = {}
    joint_pos = np.empty((frames, len(rig.bones), 3))
    joint_pos[:, 0] = root
    for i, bone in enumerate(rig.bones[1:], start=1):
        parent = index[bone.parent or "hip"]
        joint_pos[:, i] = joint_pos[:, parent] + rot.rotate(solved[:, parent], offsets[i])
        if bone.name.endswith("lower_leg"):  # re-aim the shin from the knee its clamped thigh gives
            side = bone.name.split("_")[0]
            upper = f"{side}_upper_leg"
            shin = ankles[side] - joint_pos[:, i]
            n_rest = bend_reference(rig, inputs.rest, upper, bone.name)
            world_q[:, i] = rot.from_matrix(axes_frame(shin, normals[upper]) @ axes_frame(inputs.rest_direction(bone.name), n_rest).T)
        local = rot.multiply(rot.conjugate(solved[:, parent]), world_q[:, i])
        dofs = np.flatnonzero(dof_bone == i)
        if not dofs.size:
            projected[:, i] = rot.identity((frames,))
            solved[:, i] = solved[:, parent]
            continue
        limits = (lower_lim[dofs], upper_lim[dofs])
        child = _LOWER.get(bone.name)
        if child is not None and dofs.size > 1:
            k = index[child]
            child_dof = np.flatnonzero(dof_bone == k)
            if child_dof.size == 1:
                along = inputs.rest_direction(child)
                target = rot.rotate(rot.conjugate(solved[:, parent]), rot.rotate(world_q[:, k], along))
                hinge = Hinge(target=target, along=along, axis=dof_axes[child_dof[0]], lower=float(lower_lim[child_dof[0]]), upper=float(upper_lim[child_dof[0]]))
                local = untwist(local, inputs.rest_direction(bone.name), dof_axes[dofs], limits, hinge)
        angles = split_angles(local[:, None], np.zeros(dofs.size, dtype=int), dof_axes[dofs], limits=limits)
        outside = (angles < lower_lim[dofs] - CLAMP_TOLERANCE_RAD) | (angles > upper_lim[dofs] + CLAMP_TOLERANCE_RAD)
        if outside.any():
            clamped[bone.name] = int(outside.any(axis=1).sum())
        angles = np.clip(angles, lower_lim[dofs], upper_lim[dofs])
        taker = _SHARES.get(bone.name)
        if taker is not None:
            angles = share(angles, dofs, solved[:, parent], world_q[:, index[taker]], np.flatnonzero(dof_bone == index[taker]), dof_axes, lower_lim, upper_lim)
        projected[:, i] = _compose(angles, dof_axes[dofs])
        solved[:, i] = rot.multiply(solved[:, parent], projected[:, i])
    return Projected(local=projected, solved=solved, joint_pos=joint_pos, clamped_frames=clamped)


def untwist(local: np.ndarray, along: np.ndarray, axes: np.ndarray, limits: tuple[np.ndarray, np.ndarray], hinge: Hinge) -> np.ndarray:
    """Local rotations ``(F, 4)`` of a limb's upper bone (rest direction ``along``, DOF ``axes``
    and ``limits``), turned about its own axis where its limits cannot take them as they are.

    A turn about the bone's own axis leaves its direction alone and changes only the plane its
    lower bone's hinge bends in. Where the limits clamp the source's rotation (an arm raised and
    twisted past the shoulder's range), each of these turns is clamped, and the one whose clamped
    bone and best hinge angle leave the two bones' directions nearest the source's is kept.
    """
    zeros = np.zeros(len(axes), dtype=int)
    angles = split_angles(local[:, None], zeros, axes, limits=limits)
    over = np.flatnonzero(np.any((angles < limits[0]) | (angles > limits[1]), axis=-1))
    if over.size == 0:
        return local
    count = len(_TWISTS)
    turns = rot.from_axis_angle(unit(along), _TWISTS)  # (T, 4)
    tried = rot.multiply(local[over, None], turns[None]).reshape(-1, 4)  # (O*T, 4)
    done = _compose(np.clip(split_angles(tried[:, None], zeros, axes, limits=limits), limits[0], limits[1]), axes)
    wanted = np.repeat(rot.rotate(local[over], along), count, axis=0)
    error = angle(rot.rotate(done, along), wanted)
    target = rot.rotate(rot.conjugate(done), np.repeat(hinge.target[over], count, axis=0))  # in the upper bone's frame
    h = unit(hinge.axis)
    r = hinge.along - np.dot(hinge.along, h) * h
    t = target - np.sum(target * h, axis=-1, keepdims=True) * h
    theta = np.clip(rot.atan2(np.cross(r, t) @ h, t @ r), hinge.lower, hinge.upper)
    error = error + angle(rot.rotate(rot.from_axis_angle(h, theta), hinge.along), target)
    cost = error.reshape(len(over), count) + 1e-3 * np.abs(_TWISTS)
    best = np.argmin(cost, axis=1)
    out = local.copy()
    out[over] = tried.reshape(len(over), count, 4)[np.arange(len(over)), best]
    return out


def share(
    angles: np.ndarray,
    dofs: np.ndarray,
    parent: np.ndarray,
    child_target: np.ndarray,
    child_dofs: np.ndarray,
    axes: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> np.ndarray:
    """A bone's angles ``(F, K)`` changed to take over what its child cannot reach within its limits.

    Arms hanging at the sides are about 90 degrees from the rig's T-pose, past the shoulder's
    Table II limit when the source's clavicle is raised: the clavicle drops (within its own
    limits) by what the upper arm lacks about the same axis. Likewise the lower back bends further
    when the chest is at its limit.
    """
    pairs = [(j, k) for j, d in enumerate(dofs) for k, a in enumerate(child_dofs) if np.allclose(axes[d], axes[a])]
    for _ in range(3):
        bone = rot.multiply(parent, _compose(angles, axes[dofs]))
        child = split_angles(rot.multiply(rot.conjugate(bone), child_target)[:, None], np.zeros(len(child_dofs), dtype=int), axes[child_dofs],
                             limits=(lower[child_dofs], upper[child_dofs]))
        for j, k in pairs:
            excess = child[:, k] - np.clip(child[:, k], lower[child_dofs[k]], upper[child_dofs[k]])
            angles[:, j] = np.clip(angles[:, j] + excess, lower[dofs[j]], upper[dofs[j]])
    return angles
