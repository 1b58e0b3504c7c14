"""The geometry the retarget works in: frames from two directions, the source's and the rig's bone
segments, and the turns between them.

Shapes: ``F`` frames, ``P`` source points (joints then end sites); directions ``(..., 3)``;
rotation matrices ``(..., 3, 3)`` whose columns are a frame's axes in the world.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mocap.pipeline import kernels
from mocap.pipeline import rotations as rot
from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .mapping import Mapping
from .topology import rest_points

__all__ = [
    "segment_points",
    "segments_by_bone",
    "spine_split",
    "unit",
    "angle",
    "axes_frame",
    "bone_segments",
    "split_spine",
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
    v = np.asarray(v, dtype=np.float64)
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    return v / np.maximum(n, 1e-12)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle ``(...,)`` in radians between directions ``a`` and ``b`` ``(..., 3)``."""
    cos = np.sum(unit(a) * unit(b), axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def axes_frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` with columns (primary, secondary made orthogonal, their
    cross); a secondary along the primary gives any perpendicular (:func:`mocap.pipeline.kernels.axes_frame`)."""
    primary, secondary = np.asarray(primary, dtype=np.float64), np.asarray(secondary, dtype=np.float64)
    if primary.shape == secondary.shape:
        shape = primary.shape
        a, b = np.ascontiguousarray(primary).reshape(-1, 3), np.ascontiguousarray(secondary).reshape(-1, 3)
    else:
        shape = np.broadcast_shapes(primary.shape, secondary.shape)
        a = np.ascontiguousarray(np.broadcast_to(primary, shape)).reshape(-1, 3)
        b = np.ascontiguousarray(np.broadcast_to(secondary, shape)).reshape(-1, 3)
    out = np.empty((len(a), 3, 3))
    _axes_frames(a, b, out)
    return out.reshape(shape[:-1] + (3, 3))


@njit(cache=True, nogil=True)
def _axes_frames(primary, secondary, out):  # type: ignore[no-untyped-def]
    for i in range(primary.shape[0]):
        m = kernels.axes_frame((primary[i, 0], primary[i, 1], primary[i, 2]), (secondary[i, 0], secondary[i, 1], secondary[i, 2]))
        for c in range(3):
            for r in range(3):
                out[i, r, c] = m[c][r]


def bone_segments(mapping: Mapping, points: np.ndarray, *, spine_ratio: float | None = None) -> Segments:
    """Source start and end points ``(..., 3)`` of each mapped rig bone, from points ``(..., P, 3)``.

    With ``spine_ratio`` (the rig's hip_to_torso length over its torso length), the two spine
    bones split the source's spine (hips, the joints folded into them, the torso's end) at the
    point that divides it in the rig's proportions: the rig's chest then lies on the source's
    spine, and its hips-to-neck line is the source's, whatever their joint counts and lengths.
    """
    bones, starts, ends, weights = segment_points(mapping)
    points = np.asarray(points, dtype=np.float64)
    shape = points.shape[:-2]
    flat = np.ascontiguousarray(points).reshape(-1, points.shape[-2], 3)
    start = np.empty((len(flat), len(bones), 3))
    end = np.empty((len(flat), len(bones), 3))
    _gather_segments(flat, starts, ends, weights, np.arange(len(bones)), start, end)
    start, end = start.reshape(shape + (len(bones), 3)), end.reshape(shape + (len(bones), 3))
    out = {bone: (start[..., i, :], end[..., i, :]) for i, bone in enumerate(bones)}
    return out if spine_ratio is None else split_spine(mapping, points, out, spine_ratio)


def split_spine(mapping: Mapping, points: np.ndarray, segments: Segments, spine_ratio: float) -> Segments:
    """``segments`` (:func:`bone_segments` of ``points``) with the two spine bones split in the
    rig's proportions (``spine_ratio``: its hip_to_torso length over its torso length)."""
    if "hip_to_torso" not in segments or "torso" not in segments:
        return segments
    split = spine_split(mapping, points, segments["torso"][1], spine_ratio)
    if split is None:
        return segments
    out = dict(segments)
    out["hip_to_torso"] = (segments["hip_to_torso"][0], split)
    out["torso"] = (split, segments["torso"][1])
    return out


def spine_split(mapping: Mapping, points: np.ndarray, torso_end: np.ndarray, spine_ratio: float) -> np.ndarray | None:
    """The point ``(..., 3)`` that splits the source's spine (its hips, the joints folded into the
    spine bones, the torso's end ``torso_end``) in the rig's proportions, or None without hips."""
    hip = mapping.start("hip")
    if hip is None:
        return None
    inner = [j for bone in ("hip_to_torso", "torso") for j in mapping.chains.get(bone, ()) if j != hip]
    return _split_point(np.concatenate((points[..., [hip, *inner], :], torso_end[..., None, :]), axis=-2), spine_ratio)


@njit(cache=True, nogil=True)
def _gather_segments(points, starts, ends, weights, rows, start, end):  # type: ignore[no-untyped-def]
    """Each bone's start point and the weighted mean of its end points, frame by frame, into row
    ``rows[b]`` of ``start`` and ``end`` ``(F, R, 3)``."""
    for f in range(points.shape[0]):
        for b in range(starts.shape[0]):
            r = rows[b]
            for c in range(3):
                start[f, r, c] = points[f, starts[b], c]
                total = 0.0
                for e in range(ends.shape[1]):
                    if weights[b, e] != 0.0:
                        total += points[f, ends[b, e], c] * weights[b, e]
                end[f, r, c] = total


def segments_by_bone(mapping: Mapping, points: np.ndarray, index: dict[str, int], spine_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`bone_segments` of points ``(F, P, 3)`` with the spine split (``spine_ratio``), as
    start and end points ``(F, B, 3)`` by rig bone index (``index``; zeros where unmapped), and
    which bones are mapped ``(B,)``."""
    bones, starts, ends, weights = segment_points(mapping)
    rows = np.array([index[bone] for bone in bones], dtype=np.int64)
    start = np.zeros((len(points), len(index), 3))
    end = np.zeros((len(points), len(index), 3))
    _gather_segments(np.ascontiguousarray(points, dtype=np.float64), starts, ends, weights, rows, start, end)
    mapped = np.zeros(len(index), dtype=bool)
    mapped[rows] = True
    h2t, torso = index["hip_to_torso"], index["torso"]
    if mapped[h2t] and mapped[torso]:
        split = spine_split(mapping, points, end[:, torso], spine_ratio)
        if split is not None:
            end[:, h2t] = split
            start[:, torso] = split
    return start, end, mapped


@per_object(maxsize=64)
def segment_points(mapping: Mapping) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    """The mapped bones, their start points ``(B,)``, end points ``(B, E)`` and the weights
    ``(B, E)`` that average those (each mapping's worked out once)."""
    hip = mapping.start("hip")
    bones: list[str] = []
    starts: list[int] = []
    ends: list[list[int]] = []
    for bone, end in mapping.ends.items():
        start = hip if bone == "hip_to_torso" else mapping.start(bone)
        if start is None:
            continue
        bones.append(bone)
        starts.append(start)
        ends.append(list(end))
    width = max((len(e) for e in ends), default=1)
    index = np.zeros((len(ends), width), dtype=np.intp)
    weights = np.zeros((len(ends), width))
    for i, points in enumerate(ends):
        index[i, : len(points)] = points
        weights[i, : len(points)] = 1.0 / len(points)
    result = (tuple(bones), np.array(starts, dtype=np.intp), index, weights)
    for array in result[1:]:
        array.flags.writeable = False
    return result


def _split_point(polyline: np.ndarray, ratio: float) -> np.ndarray:
    """The point P ``(..., 3)`` on each polyline ``(..., K, 3)`` with |P - first| = ratio |last - P|."""
    shape = polyline.shape
    flat = np.ascontiguousarray(polyline, dtype=np.float64).reshape(-1, shape[-2], 3)
    out = np.empty((flat.shape[0], 3))
    _split_points(flat, float(ratio), out)
    return out.reshape(shape[:-2] + (3,))


@njit(cache=True, nogil=True)
def _split_points(polylines, ratio, out):  # type: ignore[no-untyped-def]
    """:func:`_split_point` of each polyline ``(N, K, 3)`` into ``out`` ``(N, 3)``: bisection on the
    distance along it (|P - first| - ratio |last - P| grows along the spine)."""
    n, count = polylines.shape[0], polylines.shape[1]
    along = np.empty(count)
    for i in range(n):
        along[0] = 0.0
        for j in range(1, count):
            d0 = polylines[i, j, 0] - polylines[i, j - 1, 0]
            d1 = polylines[i, j, 1] - polylines[i, j - 1, 1]
            d2 = polylines[i, j, 2] - polylines[i, j - 1, 2]
            along[j] = along[j - 1] + math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        low, high = 0.0, along[count - 1]
        px = py = pz = 0.0
        for step in range(41):
            s = 0.5 * (low + high)
            k = 0  # the segment the distance s falls in
            while k < count - 2 and along[k + 1] < s:
                k += 1
            length = along[k + 1] - along[k]
            u = min(1.0, max(0.0, (s - along[k]) / max(length, 1e-12)))
            px = polylines[i, k, 0] + u * (polylines[i, k + 1, 0] - polylines[i, k, 0])
            py = polylines[i, k, 1] + u * (polylines[i, k + 1, 1] - polylines[i, k, 1])
            pz = polylines[i, k, 2] + u * (polylines[i, k + 1, 2] - polylines[i, k, 2])
            if step == 40:
                break
            a0, a1, a2 = px - polylines[i, 0, 0], py - polylines[i, 0, 1], pz - polylines[i, 0, 2]
            b0, b1, b2 = polylines[i, count - 1, 0] - px, polylines[i, count - 1, 1] - py, polylines[i, count - 1, 2] - pz
            if math.sqrt(a0 * a0 + a1 * a1 + a2 * a2) > ratio * math.sqrt(b0 * b0 + b1 * b1 + b2 * b2):
                high = s
            else:
                low = s
        out[i, 0], out[i, 1], out[i, 2] = px, py, pz


def hip_axes(mapping: Mapping, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Up (hips to torso) and left (right thigh to left thigh) ``(..., 3)`` of source poses ``(..., P, 3)``."""
    segments = bone_segments(mapping, points)
    return segments["hip"][1] - segments["hip"][0], segments["left_upper_leg"][0] - segments["right_upper_leg"][0]


@per_object()
def rig_segments(rig: Rig) -> Segments:
    """Start and end points ``(3,)`` of the rig's bones in its rest pose (a T-pose); read-only,
    worked out once per rig."""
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
        start, stop = points[i].copy(), end.copy()
        start.setflags(write=False)
        stop.setflags(write=False)
        out[bone.name] = (start, stop)
    return out


def spine_ratio(rest: Segments) -> float:
    """The rig's hip_to_torso length over its torso length (``rest`` from :func:`rig_segments`)."""
    h2t, torso = (float(np.linalg.norm(rest[b][1] - rest[b][0])) for b in ("hip_to_torso", "torso"))
    return h2t / max(torso, 1e-9)


def bend_reference(rig: Rig, rest: Segments, upper: str, lower: str) -> np.ndarray:
    """The rig's bend-plane normal ``(3,)`` of a limb at rest (``rest``: its rest segments, at any
    scale): the lower bone's hinge, bent half-way."""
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


@njit(cache=True, nogil=True)
def neutral_turn(direction, wanted, secondary):  # type: ignore[no-untyped-def]
    """The turn ``(3, 3)``, in a bone's frame (its direction first), that takes its source
    ``direction`` ``(N, 3)`` on the neutral frames to where the rig has it there, along ``wanted``
    ``(N, 3)``: the mean of the frames' turns (secondary directions ``(N, 3)`` fix their twist),
    made a rotation (the nearest, by SVD). Compiled; the arrays are float64."""
    total = np.zeros((3, 3))
    _turn_sum(direction, wanted, secondary, total)
    u, _, vt = np.linalg.svd(total / direction.shape[0])
    if np.linalg.det(u @ vt) < 0.0:
        u[:, 2] = -u[:, 2]
    return u @ vt


@njit(cache=True, nogil=True)
def _turn_sum(direction, wanted, secondary, total):  # type: ignore[no-untyped-def]
    """``total`` += the frames' turns ``A^T B``, ``A`` the frame of ``direction`` and ``B`` that of
    ``wanted``, each with its ``secondary`` (:func:`mocap.pipeline.kernels.axes_frame`)."""
    for i in range(direction.shape[0]):
        sec = (secondary[i, 0], secondary[i, 1], secondary[i, 2])
        a = kernels.axes_frame((direction[i, 0], direction[i, 1], direction[i, 2]), sec)
        b = kernels.axes_frame((wanted[i, 0], wanted[i, 1], wanted[i, 2]), sec)
        for r in range(3):
            for c in range(3):
                total[r, c] += a[r][0] * b[c][0] + a[r][1] * b[c][1] + a[r][2] * b[c][2]
