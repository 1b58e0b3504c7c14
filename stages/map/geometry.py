"""The geometry the retarget works in: frames from two directions, the source's and the rig's bone
segments, and the turns between them.

Shapes: ``F`` frames, ``P`` source points (joints then end sites); directions ``(..., 3)``;
rotation matrices ``(..., 3, 3)`` whose columns are a frame's axes in the world.
"""

from __future__ import annotations

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.rig import Rig

from .mapping import Mapping
from .topology import rest_points

__all__ = [
    "unit",
    "angle",
    "axes_frame",
    "bone_segments",
    "hip_axes",
    "rig_segments",
    "spine_ratio",
    "bend_reference",
    "swing",
    "neutral_turn",
]

Segments = dict[str, tuple[np.ndarray, np.ndarray]]


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` ``(..., 3)`` scaled to unit length (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle ``(...,)`` in radians between directions ``a`` and ``b`` ``(..., 3)``."""
    cos = np.sum(unit(a) * unit(b), axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def axes_frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` with columns (primary, secondary made orthogonal, their cross)."""
    x = unit(primary)
    z = np.cross(x, secondary)
    weak = np.linalg.norm(z, axis=-1) < 1e-9  # secondary along primary: any perpendicular will do
    if np.any(weak):
        spare = np.where(np.abs(x[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        z = np.where(weak[..., None], np.cross(x, spare), z)
    z = unit(z)
    y = np.cross(z, x)
    return np.stack((x, y, z), axis=-1)


def bone_segments(mapping: Mapping, points: np.ndarray, *, spine_ratio: float | None = None) -> Segments:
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


def hip_axes(mapping: Mapping, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Up (hips to torso) and left (right thigh to left thigh) ``(..., 3)`` of source poses ``(..., P, 3)``."""
    segments = bone_segments(mapping, points)
    return segments["hip"][1] - segments["hip"][0], segments["left_upper_leg"][0] - segments["right_upper_leg"][0]


def rig_segments(rig: Rig) -> Segments:
    """Start and end points ``(3,)`` of the rig's bones in its rest pose (a T-pose)."""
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


def spine_ratio(rest: Segments) -> float:
    """The rig's hip_to_torso length over its torso length (``rest`` from :func:`rig_segments`)."""
    h2t, torso = (float(np.linalg.norm(rest[b][1] - rest[b][0])) for b in ("hip_to_torso", "torso"))
    return h2t / max(torso, 1e-9)


def bend_reference(rig: Rig, rest: Segments, upper: str, lower: str) -> np.ndarray:
    """The rig's bend-plane normal ``(3,)`` of a limb at rest: the lower bone's hinge, bent half-way."""
    dof = rig.bone(lower).dofs[0]
    u = rest[upper][1] - rest[upper][0]
    l_rest = rest[lower][1] - rest[lower][0]
    bent = rot.rotate(rot.from_axis_angle(np.array(dof.axis), np.array(0.5 * (dof.lower + dof.upper))), l_rest)
    return unit(np.cross(u, bent))


def swing(start: np.ndarray, end: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` ``(F, 3)`` turned by the shortest rotation that takes direction ``start`` to ``end``
    (``(F, 3)`` each; opposite directions: about any axis perpendicular to them)."""
    a, b = unit(start), unit(end)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    cos = np.sum(a * b, axis=-1, keepdims=True)
    k = axis / np.maximum(sin, 1e-12)
    opposite = (sin < 1e-9) & (cos < 0.0)
    if np.any(opposite):
        spare = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        k = np.where(opposite, unit(np.cross(a, spare)), k)
    return v * cos + np.cross(k, v) * sin + k * np.sum(k * v, axis=-1, keepdims=True) * (1.0 - cos)


def neutral_turn(direction: np.ndarray, wanted: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """The turn ``(3, 3)``, in a bone's frame (its direction first), that takes its source
    ``direction`` ``(N, 3)`` on the neutral frames to where the rig has it there, along ``wanted``
    ``(N, 3)``: the mean of the frames' turns (secondary directions ``(N, 3)`` fix their twist)."""
    turns = np.swapaxes(axes_frame(direction, secondary), -1, -2) @ axes_frame(wanted, secondary)
    u, _, vt = np.linalg.svd(turns.mean(axis=0))
    if np.linalg.det(u @ vt) < 0.0:
        u[:, -1] = -u[:, -1]
    return u @ vt
