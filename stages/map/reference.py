"""The source's world pose, computed once per clip, and the frames the mapper takes as its standing
reference instead of the skeleton's zero pose.

A skeleton's zero pose (all local rotations identity) is a standing T-pose in some conventions
and nothing of the kind in others: Character Creator's offsets are in each parent's bone frame, so
its zero pose is folded; CesiumMan's is its Z-up bind pose; a file may rotate every joint's rest
frame and bake the inverse into the motion. The world motion is what the take shows, so the mapper
reads everything from it: the shape it recognises, the sides, the bone lengths and the standing
pose it measures the hips' and feet's turns from, all come from frames of the clip.

- :func:`leading_reference_frames`: how many frames at the start are a reference pose (a T-pose
  held for one or more frames before the take jumps to its first real frame).
- :func:`standing_frame`: the frame that stands the body up best: with a mapping, the spine most
  upright, the legs straightest and both feet lowest; without one (to recognise the shape), the
  frame the body is tallest in with two feet down: of its lowest tips, the lowest one and the
  lowest one a foot's width away from it both near the floor.

Shapes: ``F`` frames, ``P`` points (joints then end sites, as
:func:`mocap.pipeline.kinematics.world_positions` gives them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mocap.pipeline import contact
from mocap.pipeline import kernels as k
from mocap.pipeline import rotations as rot
from mocap.pipeline.contact import PLANTED_HEIGHT_M, percentile
from mocap.pipeline.kinematics import end_site_positions, rest_pose, world_points
from mocap.pipeline.motion import Motion
from mocap.pipeline.skeleton import Skeleton

from .geometry import Segments, axes_frame, bone_segments
from .mapping import Mapping

__all__ = ["SourcePose", "Reference", "source_pose", "leading_reference_frames", "standing_frame", "take_reference", "rest_reference", "clip_reference", "flat_frames"]

#: A pose that moves less than this (m, root-relative, any point) from one frame to the next is held.
_HELD_M = 0.01
#: Planted frames enough to take a flat foot's line from.
_FEW = 3
#: The jump out of a held reference pose: at least this far (m) ...
_JUMP_M = 0.10
#: ... and this many times the clip's own largest steps (99th percentile).
_JUMP_RATIO = 8.0


@dataclass(frozen=True)
class SourcePose:
    """A clip's world pose on every frame.

    Attributes:
        points: ``(F, P, 3)`` joint then end-site positions (m).
        rotations: ``(F, J, 4)`` joint world rotations (w, x, y, z).
    """

    points: np.ndarray
    rotations: np.ndarray

    def frames(self, start: int) -> SourcePose:
        return SourcePose(points=self.points[start:], rotations=self.rotations[start:])


def source_pose(motion: Motion) -> SourcePose:
    """The clip's world pose (one forward kinematics pass, shared by every step of the mapper)."""
    points, rotations = world_points(motion)
    return SourcePose(points=points, rotations=rotations)


def leading_reference_frames(points: np.ndarray) -> int:
    """How many frames at the start hold a reference pose before the take jumps to its first real
    frame (0 when it does not): a run of frames that stay within 1 cm of the first (the pose, not
    where it is), then a step of at least 10 cm and eight times the clip's largest other steps."""
    frames = len(points)
    if frames < 10:
        return 0
    steps = np.empty(frames - 1)
    _pose_steps(np.ascontiguousarray(points, dtype=np.float64), steps)
    held = 0
    while held < frames - 2 and steps[held] < _HELD_M:
        held += 1
    jump = steps[held]
    if jump > _JUMP_M and jump > _JUMP_RATIO * percentile(steps[held + 1 :], 99.0):  # the steps after the jump
        return held + 1
    return 0


@njit(cache=True, nogil=True)
def _pose_steps(points, out):  # type: ignore[no-untyped-def]
    """``out[f]``: how far (m) any point moves from frame ``f`` to ``f + 1``, relative to the root
    (the first point), for points ``(F, P, 3)``."""
    for f in range(points.shape[0] - 1):
        best = 0.0
        for p in range(points.shape[1]):
            d0 = (points[f + 1, p, 0] - points[f + 1, 0, 0]) - (points[f, p, 0] - points[f, 0, 0])
            d1 = (points[f + 1, p, 1] - points[f + 1, 0, 1]) - (points[f, p, 1] - points[f, 0, 1])
            d2 = (points[f + 1, p, 2] - points[f + 1, 0, 2]) - (points[f, p, 2] - points[f, 0, 2])
            best = max(best, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
        out[f] = best


def standing_frame(points: np.ndarray, mapping: Mapping | None = None, *, tips: np.ndarray | None = None) -> int:
    """The frame that stands the body up best (see the module docstring). ``tips``: the indices of
    the skeleton's tips (end sites and childless joints), where feet end, for the shape alone."""
    if mapping is None:
        height = np.ptp(points[..., 1], axis=1)
        if tips is None or len(tips) < 2:
            return int(np.argmax(height))
        ends = points[:, tips]  # (F, T, 3)
        lowest = np.argmin(ends[..., 1], axis=1)
        first = np.take_along_axis(ends, lowest[:, None, None], axis=1)[:, 0]
        apart = np.linalg.norm((ends - first[:, None])[..., [0, 2]], axis=-1) > 0.12 * height[:, None]
        second = np.where(apart, ends[..., 1], np.inf).min(axis=1)
        second = np.where(np.isfinite(second), second, first[:, 1] + height)
        return int(np.argmax(height - 2.0 * (second - first[:, 1])))
    hip, neck = mapping.start("hip"), mapping.start("neck")
    legs = [(thigh, knee, ankle) for thigh, knee, ankle in ((mapping.start(f"{s}_upper_leg"), mapping.start(f"{s}_lower_leg"), mapping.start(f"{s}_foot"))
                                                            for s in ("left", "right")) if thigh is not None and knee is not None and ankle is not None]
    score = np.empty(len(points))
    _standing_scores(np.ascontiguousarray(points, dtype=np.float64), int(hip), int(neck), np.array(legs, dtype=np.int64).reshape(-1, 3), score)  # type: ignore[arg-type]
    return int(np.argmax(score))


@njit(cache=True, nogil=True)
def _standing_scores(points, hip, neck, legs, score):  # type: ignore[no-untyped-def]
    """Per frame: how upright the spine is (its direction's height), plus per leg how straight it
    is (reach over length, 1 when straight) and how low its ankle is (1 at its lowest)."""
    frames = points.shape[0]
    for f in range(frames):
        s0, s1, s2 = points[f, neck, 0] - points[f, hip, 0], points[f, neck, 1] - points[f, hip, 1], points[f, neck, 2] - points[f, hip, 2]
        score[f] = s1 / max(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2), 1e-9)
    for n in range(legs.shape[0]):
        thigh, knee, ankle = legs[n, 0], legs[n, 1], legs[n, 2]
        low, high = math.inf, -math.inf
        for f in range(frames):
            low = min(low, points[f, ankle, 1])
            high = max(high, points[f, ankle, 1])
        span = max(high - low, 1e-6)
        for f in range(frames):
            reach = _distance(points, f, ankle, thigh)
            length = _distance(points, f, knee, thigh) + _distance(points, f, ankle, knee)
            score[f] += reach / max(length, 1e-9)
            score[f] += 1.0 - (points[f, ankle, 1] - low) / span


@njit(cache=True, nogil=True)
def _distance(points, f, a, b):  # type: ignore[no-untyped-def]
    d0, d1, d2 = points[f, a, 0] - points[f, b, 0], points[f, a, 1] - points[f, b, 1], points[f, a, 2] - points[f, b, 2]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@dataclass(frozen=True)
class Reference:
    """What the mapper measures the source's turns from, taken from its standing reference pose.

    Attributes:
        frame: where it was taken: the index of the clip's frame (in the clip as given, leading
            reference frames included).
        pelvis: ``(3, 3)`` the source's hip axes (up the spine, left across the thighs) in its hip
            joint's own frame: the pelvis turns as the hip joint does from there.
        feet: side -> ``(3,)`` the foot's line (ankle to toe) where it stands flat (over the frames
            it does, or in the held reference pose), in the frame of the hip axes made level (up
            the vertical, left the hips' left-right line made horizontal).
        leg_m: the source's leg length (hip joint to knee to ankle, the mean of both), meters.
        points: ``(P, 3)`` the source's points on the reference frame (m).
        held: whether it is a held reference pose before the take (a T-pose), rather than a
            frame of the take.
    """

    frame: int
    pelvis: np.ndarray
    feet: dict[str, np.ndarray]
    leg_m: float
    points: np.ndarray
    held: bool = False


def take_reference(pose: SourcePose, mapping: Mapping, *, leading: int = 0, frame_time_s: float, segments: Segments | None = None,
                   planted: dict[str, np.ndarray] | None = None) -> Reference:
    """The reference of a clip whose world pose is ``pose`` (leading reference frames included,
    ``leading`` of them): its last leading frame when it has some (a T-pose), else its best
    standing frame among the others. A foot's flat line is the held pose's, else its mean over the
    frames it stands flat (:func:`flat_frames`). ``segments``: the pose's
    :func:`~.geometry.bone_segments`, when the caller has them; ``planted``: side -> the frames
    after the leading ones its foot is planted (:func:`mocap.pipeline.contact.planted` of its
    ankle), likewise."""
    points = pose.points
    frame = leading - 1 if leading else leading + standing_frame(points[leading:], mapping)
    hip = mapping.start("hip")
    segments = bone_segments(mapping, points) if segments is None else segments
    def left(frames: np.ndarray | int) -> np.ndarray:
        return segments["left_upper_leg"][0][frames] - segments["right_upper_leg"][0][frames]

    up = segments["hip"][1][frame] - segments["hip"][0][frame]
    pelvis = rot.to_matrix(pose.rotations[frame, hip]).T @ axes_frame(up, left(frame))
    # A flat foot's line as it lies on the floor, turned with the hips about the vertical only: the
    # rig stands it so under an upright pelvis and a vertical shin (a run's stance has the pelvis
    # tipped 20 degrees forward; the foot's line in the pelvis' own axes would tip with it).
    feet = {}
    for side in ("left", "right"):
        bone = f"{side}_foot"
        if bone not in segments:
            continue
        start, end = segments[bone][0][leading:], segments[bone][1][leading:]
        on = None if planted is None else planted.get(side)
        chosen = np.array([frame]) if leading else leading + flat_frames(start, end, frame_time_s, planted=on)
        mean = np.empty(3)
        _level_line(segments[bone][0], segments[bone][1], segments["left_upper_leg"][0], segments["right_upper_leg"][0], chosen.astype(np.int64), mean)
        feet[side] = mean / max(_length(mean), 1e-12)
    legs = [sum(_length(segments[b][1][frame] - segments[b][0][frame]) for b in (f"{side}_upper_leg", f"{side}_lower_leg") if b in segments)
            for side in ("left", "right")]
    leg = 0.5 * (legs[0] + legs[1])
    return Reference(frame=int(frame), pelvis=pelvis, feet=feet, leg_m=leg, points=points[frame].copy(), held=leading > 0)


def _length(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a vector ``(3,)``, the same value, without its checks (which cost more
    than the sum)."""
    return math.sqrt(float(v.dot(v)))


@njit(cache=True, nogil=True)
def _level_line(start, end, left, right, chosen, out):  # type: ignore[no-untyped-def]
    """``out`` ``(3,)``: the mean over frames ``chosen`` of the line from ``start`` to ``end``
    ``(F, 3)`` in that frame's level hip axes (up, then the hips' left-right line ``left`` -
    ``right`` made level, then their cross)."""
    total = (0.0, 0.0, 0.0)
    for f in chosen:
        level = k.axes_frame((0.0, 1.0, 0.0), (left[f, 0] - right[f, 0], left[f, 1] - right[f, 1], left[f, 2] - right[f, 2]))
        line = (end[f, 0] - start[f, 0], end[f, 1] - start[f, 1], end[f, 2] - start[f, 2])
        total = k.add(total, (k.dot(level[0], line), k.dot(level[1], line), k.dot(level[2], line)))
    for c in range(3):
        out[c] = total[c] / chosen.shape[0]


def rest_reference(skeleton: Skeleton, mapping: Mapping) -> Reference:
    """The reference of a skeleton whose zero pose is the rig's rest pose (mocap's own rig,
    ``rest_is_reference`` in its preset): that pose, held."""
    positions, rotations = rest_pose(skeleton)
    points = np.concatenate((positions, end_site_positions(skeleton, positions, rotations)), axis=0)
    return take_reference(SourcePose(points=points[None], rotations=rotations[None]), mapping, leading=1, frame_time_s=1.0)


def clip_reference(pose: SourcePose, mapping: Mapping, skeleton: Skeleton, *, leading: int = 0, frame_time_s: float,
                   segments: Segments | None = None, planted: dict[str, np.ndarray] | None = None) -> Reference:
    """The reference of a clip: :func:`rest_reference` where the mapping says the zero pose is
    the rig's, else :func:`take_reference`."""
    if mapping.rest_is_reference:
        return rest_reference(skeleton, mapping)
    return take_reference(pose, mapping, leading=leading, frame_time_s=frame_time_s, segments=segments, planted=planted)


def flat_frames(ankle: np.ndarray, toe: np.ndarray, frame_time_s: float, *, planted: np.ndarray | None = None) -> np.ndarray:
    """The frames ``(K,)`` on which a foot stands flat, from its ankle and toe end ``(F, 3)``: the
    frames it is planted (:func:`mocap.pipeline.contact.planted`) when there are a few; else (a
    run's feet are never that slow) those its ankle and toe are both within
    :data:`~mocap.pipeline.contact.PLANTED_HEIGHT_M` of their low heights (a heel strike or a
    toe-off lifts one of them); else the one nearest to that. ``planted``: the planted frames
    ``(F,)``, when the caller has them."""
    on = np.flatnonzero(contact.planted(ankle, frame_time_s) if planted is None else planted)
    if on.size >= _FEW:
        return on
    low_ankle, low_toe = percentile(ankle[:, 1], 5.0), percentile(toe[:, 1], 5.0)
    both = (ankle[:, 1] < low_ankle + PLANTED_HEIGHT_M) & (toe[:, 1] < low_toe + PLANTED_HEIGHT_M)
    if both.any():
        return np.flatnonzero(both)
    return np.array([int(np.argmin(ankle[:, 1] - low_ankle + toe[:, 1] - low_toe))])
