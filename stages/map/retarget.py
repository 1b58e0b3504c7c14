"""Retarget a source motion onto the rig from world bone directions, never from local angles.

For every rig bone the source gives a start and an end point per frame (its mapped joints, see
:class:`~.mapping.Mapping`) and a secondary direction that fixes the twist: the hips' and
shoulders' left-right line for the trunk and head, the limb's bend-plane normal for the arms, legs,
hands and feet. The rig bone's world rotation is the one that carries the same two directions of
the rig's rest pose (a T-pose) onto them, so rest-pose conventions (T, A, arms along X, zero poses)
do not matter. The two spine bones split the source's spine in the rig's proportions. The root
follows the source's hips scaled by the ratio of leg lengths; each leg is then solved by two-bone
IK, in the source's knee plane, for an ankle where the source's thigh and shin directions put it,
pulled halfway to the source's (scaled) ankle while the foot is planted: planted feet stay planted
and bent legs keep their directions when the proportions differ. The whole clip is lifted so the feet do not go through the
floor, and a foot still below it on some frame is raised on that frame alone. Finally the local
rotations are projected onto the rig's joints (hinge knees and elbows, universal ankles) and
clamped to the Table II limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.joints import compose_angles, split_angles
from mocap.pipeline.kinematics import forward_kinematics, rest_pose, world_positions
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig
from mocap.pipeline.skeleton import Skeleton

from .mapping import Mapping
from .topology import rest_points

__all__ = ["Retargeted", "retarget", "bone_segments", "PLANTED_FOLLOW"]

#: How far a planted foot's leg follows the source's thigh and shin directions rather than the
#: source's ankle position (0: the ankle, 1: the directions).
PLANTED_FOLLOW = 0.5

_LIMBS = (
    ("left_upper_arm", "left_lower_arm"),
    ("right_upper_arm", "right_lower_arm"),
    ("left_upper_leg", "left_lower_leg"),
    ("right_upper_leg", "right_lower_leg"),
)
_TIPS = {"left_hand": "left_lower_arm", "right_hand": "right_lower_arm", "left_foot": "left_lower_leg", "right_foot": "right_lower_leg"}
#: How high a travelling foot's sole stays above the floor (m).
SWING_CLEARANCE_M = 0.02

#: Bones that take over, about shared axes, what their child cannot do within its limits.
_SHARES = {"left_shoulder": "left_upper_arm", "right_shoulder": "right_upper_arm", "hip_to_torso": "torso"}
_TRUNK = ("hip", "hip_to_torso", "torso", "neck", "left_shoulder", "right_shoulder")


@dataclass(frozen=True)
class Retargeted:
    """A retargeted clip.

    Attributes:
        motion: the clip on the rig.
        clamped_frames: rig bone -> frames on which a joint limit clamped it.
        scale: rig size / source size (leg lengths).
    """

    motion: Motion
    clamped_frames: dict[str, int]
    scale: float


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` with columns (primary, secondary made orthogonal, their cross)."""
    x = _unit(primary)
    z = np.cross(x, secondary)
    weak = np.linalg.norm(z, axis=-1) < 1e-9  # secondary along primary: any perpendicular will do
    if np.any(weak):
        spare = np.where(np.abs(x[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        z = np.where(weak[..., None], np.cross(x, spare), z)
    z = _unit(z)
    y = np.cross(z, x)
    return np.stack((x, y, z), axis=-1)


def bone_segments(mapping: Mapping, points: np.ndarray, *, spine_ratio: float | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Source start and end points ``(..., 3)`` of each mapped rig bone, from points ``(..., P, 3)``.

    With ``spine_ratio`` (the rig's hip_to_torso length over its torso length), the two spine
    bones split the source's spine (hips, the joints folded into them, the torso's end) at the
    point that divides it in the rig's proportions: the rig's chest then lies on the source's
    spine, and its hips-to-neck line is the source's, whatever their joint counts and lengths.
    """
    out = {}
    hip = mapping.start("hip")
    for bone, end in mapping.ends.items():
        start = hip if bone == "hip_to_torso" else mapping.start(bone)
        if start is None:
            continue
        out[bone] = (points[..., start, :], points[..., list(end), :].mean(axis=-2))
    if spine_ratio is not None and hip is not None and "hip_to_torso" in out and "torso" in out:
        inner = [j for bone in ("hip_to_torso", "torso") for j in mapping.chains.get(bone, ()) if j != hip]
        polyline = np.concatenate((points[..., [hip, *inner], :], out["torso"][1][..., None, :]), axis=-2)
        split = _split_point(polyline, spine_ratio)
        out["hip_to_torso"] = (out["hip_to_torso"][0], split)
        out["torso"] = (split, out["torso"][1])
    return out


def _split_point(polyline: np.ndarray, ratio: float) -> np.ndarray:
    """The point P ``(..., 3)`` on each polyline ``(..., K, 3)`` with |P - first| = ratio |last - P|."""
    steps = np.linalg.norm(np.diff(polyline, axis=-2), axis=-1)  # (..., K-1)
    along = np.concatenate((np.zeros(steps.shape[:-1] + (1,)), np.cumsum(steps, axis=-1)), axis=-1)
    first, last = polyline[..., 0, :], polyline[..., -1, :]

    def point(s: np.ndarray) -> np.ndarray:
        k = np.clip(np.sum(along[..., 1:-1] < s[..., None], axis=-1), 0, steps.shape[-1] - 1)
        a = np.take_along_axis(polyline, k[..., None, None], axis=-2)[..., 0, :]
        b = np.take_along_axis(polyline, (k + 1)[..., None, None], axis=-2)[..., 0, :]
        s0 = np.take_along_axis(along, k[..., None], axis=-1)[..., 0]
        length = np.take_along_axis(steps, k[..., None], axis=-1)[..., 0]
        u = np.clip((s - s0) / np.maximum(length, 1e-12), 0.0, 1.0)
        return a + u[..., None] * (b - a)

    low, high = np.zeros(along.shape[:-1]), along[..., -1].copy()
    for _ in range(40):  # bisection: |P - first| - ratio |last - P| grows along the spine
        mid = 0.5 * (low + high)
        p = point(mid)
        above = np.linalg.norm(p - first, axis=-1) > ratio * np.linalg.norm(last - p, axis=-1)
        high = np.where(above, mid, high)
        low = np.where(above, low, mid)
    return point(0.5 * (low + high))


def _spine_ratio(rest: dict[str, tuple[np.ndarray, np.ndarray]]) -> float:
    """The rig's hip_to_torso length over its torso length."""
    h2t, torso = (float(np.linalg.norm(rest[b][1] - rest[b][0])) for b in ("hip_to_torso", "torso"))
    return h2t / max(torso, 1e-9)


def _rig_segments(rig: Rig) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    skeleton = rig.skeleton()
    points = rest_points(skeleton)
    names = skeleton.names
    out = {}
    for i, bone in enumerate(rig.bones):
        kids = [j for j, b in enumerate(rig.bones) if b.parent == bone.name and np.linalg.norm(b.offset_m) > 1e-9]
        sites = [skeleton.num_joints + k for k, p in enumerate(skeleton.end_site_parents) if p == i]
        follow = {"hip": "torso", "hip_to_torso": "torso", "torso": "neck"}.get(bone.name)
        if follow:
            end = points[names.index(follow)]
        elif bone.name.endswith(("shoulder", "upper_arm", "lower_arm", "upper_leg", "lower_leg")):
            end = points[kids[0]]
        elif sites:
            end = points[sites[0]]
        else:
            continue
        out[bone.name] = (points[i], end)
    return out


def _bend_reference(rig: Rig, segments: dict[str, tuple[np.ndarray, np.ndarray]], upper: str, lower: str) -> np.ndarray:
    """The rig's bend-plane normal of a limb at rest (``segments`` from :func:`_rig_segments`):
    the lower bone's hinge, bent half-way."""
    dof = rig.bone(lower).dofs[0]
    u = segments[upper][1] - segments[upper][0]
    l_rest = segments[lower][1] - segments[lower][0]
    bent = rot.rotate(rot.from_axis_angle(np.array(dof.axis), np.array(0.5 * (dof.lower + dof.upper))), l_rest)
    return _unit(np.cross(u, bent))


def retarget(source: Motion, mapping: Mapping, rig: Rig, *, scale_to_source: bool = False) -> Retargeted:
    """The source motion on the rig (see the module docstring)."""
    names = [b.name for b in rig.bones]
    index = {n: i for i, n in enumerate(names)}
    points = world_positions(source)  # (F, P, 3)
    frames = points.shape[0]
    rest = _rig_segments(rig)
    spine_ratio = _spine_ratio(rest)
    src = bone_segments(mapping, points, spine_ratio=spine_ratio)
    rig_leg = sum(float(np.linalg.norm(rest[b][1] - rest[b][0])) for b in ("left_upper_leg", "left_lower_leg"))
    src_rest = bone_segments(mapping, rest_points(source.skeleton), spine_ratio=spine_ratio)
    src_leg = sum(float(np.linalg.norm(src_rest[b][1] - src_rest[b][0])) for b in ("left_upper_leg", "left_lower_leg"))
    ratio = rig_leg / max(src_leg, 1e-9)
    offsets = np.array([b.offset_m for b in rig.bones])
    if scale_to_source:
        offsets = offsets / ratio
        rest = {b: (s / ratio, e / ratio) for b, (s, e) in rest.items()}
        ratio = 1.0

    def direction(bone: str) -> np.ndarray | None:
        if bone not in src:
            return None
        d = src[bone][1] - src[bone][0]
        return d if np.all(np.linalg.norm(d, axis=-1) > 1e-6) else None

    world = np.empty((frames, len(names), 3, 3))

    def side_line(a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
        return src[a][0] - src[b][0], rest[a][0] - rest[b][0]

    hips_left = side_line("left_upper_leg", "right_upper_leg")
    arms_left = side_line("left_upper_arm", "right_upper_arm")
    trunk_left = (_unit(hips_left[0]) + _unit(arms_left[0]), _unit(hips_left[1]) + _unit(arms_left[1]))
    hip_at, neck_at = mapping.start("hip"), mapping.start("neck")
    spine_up = (points[:, neck_at] - points[:, hip_at], rest["neck"][0] - rest["hip"][0])
    secondary = {
        "hip": hips_left,
        "hip_to_torso": trunk_left,
        "torso": arms_left,
        "neck": arms_left,
        "left_shoulder": spine_up,
        "right_shoulder": spine_up,
    }

    def place(bone: str, sec_src: np.ndarray, sec_rest: np.ndarray, rest_vector: np.ndarray | None = None) -> None:
        i = index[bone]
        parent = rig.bones[i].parent
        d = direction(bone)
        if d is None:  # nothing to follow: rigid with the parent
            world[:, i] = world[:, index[parent]] if parent else np.eye(3)
            return
        rest_frame = _frame(rest[bone][1] - rest[bone][0] if rest_vector is None else rest_vector, sec_rest)
        world[:, i] = _frame(d, sec_src) @ rest_frame.T

    for bone in _TRUNK:
        place(bone, *secondary[bone])
    # The pelvis turns as the source's hips joint does from its rest pose (the hips-to-chest line
    # would add the lumbar spine's bend to it), starting from the source's rest facing.
    hip_joint = mapping.start("hip")
    src_rest_points = rest_points(source.skeleton)
    rest_rot = rest_pose(source.skeleton)[1][hip_joint]
    turn = rot.to_matrix(rot.multiply(forward_kinematics(source)[1][:, hip_joint], rot.conjugate(rest_rot)))
    facing = _frame(*_hip_axes(mapping, src_rest_points)) @ _frame(rest["hip"][1] - rest["hip"][0], hips_left[1]).T
    world[:, index["hip"]] = turn @ facing
    normals: dict[str, np.ndarray] = {}
    for upper, lower in _LIMBS:
        n_rest = _bend_reference(rig, rest, upper, lower)
        parent = world[:, index[rig.bone(upper).parent or "hip"]]
        u, l = direction(upper), direction(lower)
        guess = parent @ n_rest
        if u is not None:
            guess = guess - np.sum(guess * _unit(u), axis=-1, keepdims=True) * _unit(u)
            if l is not None:
                bend = np.cross(_unit(u), _unit(l))
                w = np.clip(np.linalg.norm(bend, axis=-1, keepdims=True) / np.sin(np.radians(12.0)), 0.0, 1.0)
                guess = w * _unit(bend) + (1.0 - w) * _unit(guess)
        normals[upper] = _unit(guess)
        place(upper, normals[upper], n_rest)
        place(lower, normals[upper], n_rest)
        tip = next(t for t, parent_bone in _TIPS.items() if parent_bone == lower)
        # A foot matches the source's rest-pose foot line, not the rig's: the rig's runs to the sole
        # under the toes, a source's to its toe joint or tip (higher), and matching those would
        # stand the rig on its heels. Both rest poses stand flat, so this keeps the soles flat.
        foot_rest = facing.T @ (src_rest[tip][1] - src_rest[tip][0]) if tip.endswith("foot") and tip in src_rest else None
        place(tip, normals[upper], n_rest, foot_rest)

    world[:, index["hip"]] = _tilt_pelvis(rig, world, index)

    # Root and legs: the middle of the rig's hip joints on the (scaled) middle of the source's.
    src_hips = 0.5 * (src["left_upper_leg"][0] + src["right_upper_leg"][0])
    rig_hips = 0.5 * (offsets[index["left_upper_leg"]] + offsets[index["right_upper_leg"]])
    root = src_hips * ratio - np.einsum("fij,j->fi", world[:, index["hip"]], rig_hips)
    ankles = {}
    for side in ("left", "right"):
        ankles[side] = src[f"{side}_foot"][0] * ratio
    lowest = {side: _sole_height(rig, side, ankles[side], world[:, index[f"{side}_foot"]]) for side in ankles}
    # The floor: where the soles are on the frames the source's feet are planted (their median),
    # else the clip's lowest 2 %.
    dt = float(source.frame_time_s)
    planted = {side: planted_frames(src[f"{side}_foot"][0], dt) for side in ankles}
    stance = np.concatenate([lowest[side][planted[side]] for side in ankles])
    floor = np.minimum(lowest["left"], lowest["right"])
    lift = -float(np.median(stance)) if stance.size >= 5 else -float(np.percentile(floor, 2.0))
    root = root + np.array([0.0, lift, 0.0])
    for side in ankles:
        ankles[side] = ankles[side] + np.array([0.0, lift, 0.0])
        # A foot moving over the floor clears it (SWING_CLEARANCE_M at a walking foot's speed):
        # a foot that skims the floor while it travels is a sliding foot in physics, and the
        # friction that stops it stops the body. A foot still through the floor is raised too.
        clearance = SWING_CLEARANCE_M * np.clip((_speed(ankles[side], dt) - 0.3) / 0.5, 0.0, 1.0)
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
        u, l = direction(upper), direction(lower)
        if u is not None and l is not None:
            follow = hip_joint + l1 * _unit(u) + l2 * _unit(l)
            w = 1.0 - (1.0 - PLANTED_FOLLOW) * _eased(planted[side], max(1, int(round(0.1 / dt))))
            ankles[side] = ankles[side] + w[:, None] * (follow - ankles[side])
        thigh, shin = _two_bone(hip_joint, ankles[side], normals[upper], l1, l2)
        n_rest = _bend_reference(rig, rest, upper, lower)
        world[:, index[upper]] = _frame(thigh, normals[upper]) @ _frame(rest[upper][1] - rest[upper][0], n_rest).T
        world[:, index[lower]] = _frame(shin, normals[upper]) @ _frame(rest[lower][1] - rest[lower][0], n_rest).T

    # Local rotations, projected onto the rig's joints and clamped to their limits, parents
    # first: each bone is solved against its parent's projected rotation, so that it makes up
    # in the world for what its parent could not do.
    world_q = rot.from_matrix(world)
    dof_bone = np.array([i for i, b in enumerate(rig.bones) for _ in b.dofs], dtype=int)
    dof_axes = np.array([d.axis for b in rig.bones for d in b.dofs], dtype=np.float64).reshape(-1, 3)
    lower_lim = np.array([d.lower for b in rig.bones for d in b.dofs])
    upper_lim = np.array([d.upper for b in rig.bones for d in b.dofs])
    projected = np.empty_like(world_q)
    solved = np.empty_like(world_q)
    projected[:, 0] = solved[:, 0] = world_q[:, 0]
    clamped: dict[str, int] = {}
    joint_pos = np.empty((frames, len(names), 3))
    joint_pos[:, 0] = root
    for i, bone in enumerate(rig.bones[1:], start=1):
        parent = index[bone.parent or "hip"]
        joint_pos[:, i] = joint_pos[:, parent] + rot.rotate(solved[:, parent], offsets[i])
        if bone.name.endswith("lower_leg"):  # re-aim the shin from the knee its clamped thigh gives
            side = bone.name.split("_")[0]
            upper = f"{side}_upper_leg"
            shin = ankles[side] - joint_pos[:, i]
            n_rest = _bend_reference(rig, rest, upper, bone.name)
            world_q[:, i] = rot.from_matrix(_frame(shin, normals[upper]) @ _frame(rest[bone.name][1] - rest[bone.name][0], n_rest).T)
        local = rot.multiply(rot.conjugate(solved[:, parent]), world_q[:, i])
        dofs = np.flatnonzero(dof_bone == i)
        if dofs.size:
            angles = split_angles(local[:, None], np.zeros(dofs.size, dtype=int), dof_axes[dofs])
            outside = (angles < lower_lim[dofs]) | (angles > upper_lim[dofs])
            if outside.any():
                clamped[bone.name] = int(outside.any(axis=1).sum())
            angles = np.clip(angles, lower_lim[dofs], upper_lim[dofs])
            child = _SHARES.get(bone.name)
            if child is not None:
                angles = _share(angles, dofs, solved[:, parent], world_q[:, index[child]], np.flatnonzero(dof_bone == index[child]), dof_axes, lower_lim, upper_lim)
            local = _compose(angles, dof_axes[dofs])
        else:
            local = rot.identity((frames,))
        projected[:, i] = local
        solved[:, i] = rot.multiply(solved[:, parent], local)
    # Where a clamped joint keeps a planted foot off its mark, the body slides over to put it back
    # (easing in and out over a tenth of a second); a foot still through the floor lifts the body.
    shift = np.zeros((frames, 3))
    weight_sum = np.zeros(frames)
    sole = np.full(frames, np.inf)
    for side in ("left", "right"):
        foot = index[f"{side}_foot"]
        ankle = joint_pos[:, foot]
        weight = _eased(planted[side], max(1, int(round(0.1 / dt))))
        miss = ankles[side] - ankle
        shift[:, [0, 2]] += weight[:, None] * miss[:, [0, 2]]
        weight_sum += weight
        sole = np.minimum(sole, _sole_height(rig, side, ankle, rot.to_matrix(solved[:, foot])))
    root = root + shift / np.maximum(weight_sum, 1.0)[:, None]
    root = root + np.maximum(0.0, -sole)[:, None] * np.array([0.0, 1.0, 0.0])
    skeleton = rig.skeleton() if not scale_to_source else _scaled(rig.skeleton(), offsets)
    motion = Motion(
        name=source.name,
        skeleton=skeleton,
        frame_time_s=source.frame_time_s,
        root_translation_m=root,
        local_rotations_quat_wxyz=rot.normalize(projected),
        source=source.source.on_new_skeleton(mapped_from=source.skeleton.names[0]),
    )
    return Retargeted(motion=motion, clamped_frames=clamped, scale=ratio)


def _tilt_pelvis(rig: Rig, world: np.ndarray, index: dict[str, int]) -> np.ndarray:
    """The pelvis world rotations ``(F, 3, 3)``, pitched to take over hip flexion past its limit.

    A trunk folded onto the thighs (mocapbank's sit-to-stand: about 145 degrees between them,
    Table II's hip allows 1.9 rad) cannot be a hip angle alone; a person tilts the pelvis. The
    pelvis turns about the thigh's first (outermost) axis by what the more flexed thigh exceeds, so
    both thighs come back within range, and the lower back, solved against the tilted pelvis,
    bends the other way to keep the trunk where the source has it.
    """
    hip = world[:, index["hip"]]
    excess = np.zeros(len(hip))
    axis = None
    for side in ("left", "right"):
        bone = rig.bone(f"{side}_upper_leg")
        if not bone.dofs:
            return hip
        first = bone.dofs[0]
        local = rot.from_matrix(np.swapaxes(hip, -1, -2) @ world[:, index[bone.name]])
        angles = split_angles(local[:, None], np.zeros(len(bone.dofs), dtype=int), np.array([d.axis for d in bone.dofs]))
        over = np.maximum(angles[:, 0] - first.upper, 0.0) + np.minimum(angles[:, 0] - first.lower, 0.0)
        excess = np.where(np.abs(over) > np.abs(excess), over, excess)
        axis = np.array(first.axis) if axis is None else axis
    if axis is None or not np.any(excess):
        return hip
    turn = rot.to_matrix(rot.from_axis_angle(axis, excess))
    return hip @ turn


def _compose(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    return compose_angles(angles, np.zeros(len(axes), dtype=int), axes, 1)[:, 0]


def _share(
    angles: np.ndarray,
    dofs: np.ndarray,
    parent: np.ndarray,
    arm_target: np.ndarray,
    arm_dofs: np.ndarray,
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
    pairs = [(j, k) for j, d in enumerate(dofs) for k, a in enumerate(arm_dofs) if np.allclose(axes[d], axes[a])]
    for _ in range(3):
        clavicle = rot.multiply(parent, _compose(angles, axes[dofs]))
        arm = split_angles(rot.multiply(rot.conjugate(clavicle), arm_target)[:, None], np.zeros(len(arm_dofs), dtype=int), axes[arm_dofs])
        for j, k in pairs:
            excess = arm[:, k] - np.clip(arm[:, k], lower[arm_dofs[k]], upper[arm_dofs[k]])
            angles[:, j] = np.clip(angles[:, j] + excess, lower[dofs[j]], upper[dofs[j]])
    return angles


def planted_frames(ankle: np.ndarray, frame_time_s: float) -> np.ndarray:
    """Frames ``(F,)`` on which an ankle ``(F, 3)`` is planted: slow (under 15 cm/s) and within 4 cm
    of its lowest height (5th percentile)."""
    speed = np.zeros(len(ankle))
    if len(ankle) > 1:
        step = np.linalg.norm(np.diff(ankle, axis=0), axis=1) / frame_time_s
        speed[1:] = step
        speed[0] = step[0]
    low = np.percentile(ankle[:, 1], 5.0)
    return (speed < 0.15) & (ankle[:, 1] < low + 0.04)


def _speed(points: np.ndarray, frame_time_s: float) -> np.ndarray:
    """Horizontal speed ``(F,)`` (m/s) of points ``(F, 3)``."""
    out = np.zeros(len(points))
    if len(points) > 1:
        step = np.linalg.norm(np.diff(points[:, [0, 2]], axis=0), axis=1) / frame_time_s
        out[1:], out[0] = step, step[0]
    return out


def _eased(mask: np.ndarray, frames: int) -> np.ndarray:
    """A 0/1 mask ``(F,)`` that is 1 where the mask is and falls off linearly over ``frames`` frames."""
    out = mask.astype(float)
    for k in range(1, frames + 1):
        fade = 1.0 - k / (frames + 1)
        out[k:] = np.maximum(out[k:], fade * mask[:-k])
        out[:-k] = np.maximum(out[:-k], fade * mask[k:])
    return out


def _hip_axes(mapping: Mapping, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Up (hips to torso) and left (right thigh to left thigh) of a source pose ``(P, 3)``."""
    segments = bone_segments(mapping, points)
    return segments["hip"][1] - segments["hip"][0], segments["left_upper_leg"][0] - segments["right_upper_leg"][0]


def _scaled(skeleton: Skeleton, offsets: np.ndarray) -> Skeleton:
    factor = float(np.linalg.norm(offsets[1:]) / max(np.linalg.norm(np.asarray(skeleton.offsets_m)[1:]), 1e-12))
    return Skeleton(
        names=skeleton.names,
        parents=skeleton.parents,
        offsets_m=offsets,
        end_site_parents=skeleton.end_site_parents,
        end_site_offsets_m=np.asarray(skeleton.end_site_offsets_m) * factor,
    )


def _sole_points(rig: Rig, side: str) -> np.ndarray:
    """The four bottom corners of the rig's foot box ``(4, 3)`` in the foot's frame."""
    shape = rig.bone(f"{side}_foot").shape
    if shape is None or shape.half_extents_m is None:
        end = rig.bone(f"{side}_foot").end_m or (0.0, -0.05, 0.1)
        return np.array([end, (end[0], end[1], -0.3 * end[2])])
    c, h = np.array(shape.center_m), np.array(shape.half_extents_m)
    return np.array([c + np.array([sx * h[0], -h[1], sz * h[2]]) for sx in (-1, 1) for sz in (-1, 1)])


def _sole_height(rig: Rig, side: str, ankle: np.ndarray, foot_world: np.ndarray) -> np.ndarray:
    """Height ``(F,)`` of the lowest sole corner with the ankle at ``ankle`` and the foot turned by ``foot_world``."""
    corners = np.einsum("fij,cj->fci", foot_world, _sole_points(rig, side))
    return ankle[:, 1] + corners[..., 1].min(axis=1)


def _two_bone(hip: np.ndarray, ankle: np.ndarray, normal: np.ndarray, l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and shin directions ``(F, 3)`` that put the ankle at ``ankle``, bending about ``normal``."""
    reach = ankle - hip
    d = np.linalg.norm(reach, axis=-1)
    d = np.clip(d, abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-4))
    h = _unit(reach)
    n = _unit(normal - np.sum(normal * h, axis=-1, keepdims=True) * h)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d), -1.0, 1.0)
    a = np.arccos(cos_a)
    # Rotate h by -a about n (Rodrigues; n is orthogonal to h).
    thigh = h * np.cos(-a)[:, None] + np.cross(n, h) * np.sin(-a)[:, None]
    knee = hip + l1 * thigh
    shin = _unit(hip + h * d[:, None] - knee)
    return thigh, shin
