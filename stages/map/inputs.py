"""What every phase of the retarget reads: the source's bone segments and world pose, the rig's rest
segments and proportions, the scale between them, the standing reference and the planted feet.

Shapes: ``F`` frames, ``B`` rig bones; source segments ``(F, 3)`` start and end points per bone;
rig rest segments ``(3,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mocap.pipeline.contact import planted
from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .geometry import Segments, rig_segments, segments_by_bone, spine_ratio
from .mapping import Mapping
from .reference import Reference, SourcePose

__all__ = ["RetargetInputs", "SourceSegments", "retarget_inputs", "source_segments", "feet_planted"]


@dataclass(frozen=True, kw_only=True)
class RetargetInputs:
    """The retarget's inputs, built once by :func:`retarget_inputs`.

    Attributes:
        rig: the rig mapped onto.
        index: rig bone name -> its index.
        rest: the rig's rest segments (scaled to the source with ``scale = "source"``).
        offsets: ``(B, 3)`` the rig's bone offsets (m), scaled likewise.
        ratio: how much the source's positions are scaled by (rig legs over source legs; 1 when
            the rig takes the source's size).
        spine_ratio: the rig's hip_to_torso length over its torso length.
        source: the source's bone segments, the spine split in the rig's proportions.
        pose: the source's world pose.
        mapping: the source joints of each rig bone.
        reference: the standing reference the source's turns are measured from.
        frame_time_s: seconds per frame.
        planted: side -> ``(F,)`` the frames its source foot is planted
            (:func:`mocap.pipeline.contact.planted`).
        eased: side -> ``(F,)`` 1 on the frames the foot is planted, falling off over a tenth
            of a second (:func:`eased`).
        starts, ends: ``(F, B, 3)`` the source segments by rig bone index (zeros where unmapped).
        has_direction: ``(B,)`` whether the rig bone has a source direction on every frame.
    """

    rig: Rig
    index: dict[str, int]
    rest: Segments
    offsets: np.ndarray
    ratio: float
    spine_ratio: float
    source: Segments
    pose: SourcePose
    mapping: Mapping
    reference: Reference
    frame_time_s: float
    planted: dict[str, np.ndarray]
    eased: dict[str, np.ndarray]
    starts: np.ndarray
    ends: np.ndarray
    has_direction: np.ndarray

    @property
    def frames(self) -> int:
        return int(self.pose.points.shape[0])

    def direction(self, bone: str) -> np.ndarray | None:
        """The source bone's direction ``(F, 3)`` (start to end), or None where it has none on
        some frame."""
        i = self.index[bone]
        return self.ends[:, i] - self.starts[:, i] if self.has_direction[i] else None

    def rest_direction(self, bone: str) -> np.ndarray:
        """The rig bone's rest direction ``(3,)``."""
        return self.rest[bone][1] - self.rest[bone][0]


@dataclass(frozen=True)
class SourceSegments:
    """The source's bone segments by rig bone index, the spine split in the rig's proportions
    (:func:`source_segments`).

    Attributes:
        starts, ends: ``(F, B, 3)`` each rig bone's source start and end points (zeros where
            unmapped).
        mapped: ``(B,)`` which rig bones the mapping gives.
        index: rig bone name -> its index.
    """

    starts: np.ndarray
    ends: np.ndarray
    mapped: np.ndarray
    index: dict[str, int]

    def frames(self, start: int) -> SourceSegments:
        """The segments from frame ``start`` on."""
        return SourceSegments(starts=self.starts[start:], ends=self.ends[start:], mapped=self.mapped, index=self.index)

    def named(self) -> Segments:
        """Rig bone -> its (start, end) points ``(F, 3)``, for the mapped bones (views)."""
        return {bone: (self.starts[:, i], self.ends[:, i]) for bone, i in self.index.items() if self.mapped[i]}


def source_segments(mapping: Mapping, points: np.ndarray, rig: Rig) -> SourceSegments:
    """The source's segments on the frames of ``points`` ``(F, P, 3)``, by ``rig``'s bone index."""
    constants = _rig_constants(rig)
    starts, ends, mapped = segments_by_bone(mapping, points, constants.index, constants.spine_ratio)
    return SourceSegments(starts=starts, ends=ends, mapped=mapped, index=constants.index)


def retarget_inputs(pose: SourcePose, mapping: Mapping, rig: Rig, reference: Reference, *, frame_time_s: float, scale_to_source: bool,
                    planted: dict[str, np.ndarray] | None = None, segments: SourceSegments | None = None) -> RetargetInputs:
    """The inputs of one clip's retarget (``planted``: side -> the frames its foot is planted
    (:func:`feet_planted`); ``segments``: :func:`source_segments` of the pose; each when the
    caller has them)."""
    constants = _rig_constants(rig)
    rest, ratio_spine, offsets, index = constants.rest, constants.spine_ratio, constants.offsets, constants.index
    ratio = constants.leg_m / max(reference.leg_m, 1e-9)
    if scale_to_source:
        offsets = offsets / ratio
        rest = {b: (s / ratio, e / ratio) for b, (s, e) in rest.items()}
        ratio = 1.0
    segments = source_segments(mapping, pose.points, rig) if segments is None else segments
    starts, ends, mapped = segments.starts, segments.ends, segments.mapped
    source = segments.named()
    feet = feet_planted(source, frame_time_s) if planted is None else planted
    d = ends - starts
    has_direction = mapped & np.all(np.einsum("fbi,fbi->fb", d, d) > 1e-12, axis=0)
    return RetargetInputs(
        rig=rig,
        index=index,
        rest=rest,
        offsets=offsets,
        ratio=ratio,
        spine_ratio=ratio_spine,
        source=source,
        pose=pose,
        mapping=mapping,
        reference=reference,
        frame_time_s=frame_time_s,
        planted=feet,
        eased={side: eased(on, max(1, int(round(0.1 / frame_time_s)))) for side, on in feet.items()},
        starts=starts,
        ends=ends,
        has_direction=has_direction,
    )


@dataclass(frozen=True)
class _RigConstants:
    """A rig's rest segments, its spine ratio, its leg length (m), its bone offsets ``(B, 3)``
    and its bones' indices, worked out once per rig."""

    rest: Segments
    spine_ratio: float
    leg_m: float
    offsets: np.ndarray
    index: dict[str, int]


@per_object()
def _rig_constants(rig: Rig) -> _RigConstants:
    rest = rig_segments(rig)
    offsets = np.array([b.offset_m for b in rig.bones])
    offsets.setflags(write=False)
    return _RigConstants(rest=rest, spine_ratio=spine_ratio(rest), leg_m=sum(float(np.linalg.norm(rest[b][1] - rest[b][0])) for b in ("left_upper_leg", "left_lower_leg")),
                         offsets=offsets, index={b.name: i for i, b in enumerate(rig.bones)})


def feet_planted(segments: Segments, frame_time_s: float) -> dict[str, np.ndarray]:
    """Side -> the frames ``(F,)`` the source foot whose segments are ``segments`` is planted
    (:func:`mocap.pipeline.contact.planted` of its ankle, the foot's start)."""
    return {side: planted(segments[f"{side}_foot"][0], frame_time_s) for side in ("left", "right")}


def eased(mask: np.ndarray, frames: int) -> np.ndarray:
    """A 0/1 mask ``(F,)`` that is 1 where the mask is and falls off linearly over ``frames`` frames."""
    out = np.asarray(mask).astype(float)
    _ease(np.ascontiguousarray(mask, dtype=np.bool_), frames, out)
    return out


@njit(cache=True, nogil=True)
def _ease(mask, frames, out):  # type: ignore[no-untyped-def]
    n = mask.shape[0]
    for k in range(1, frames + 1):
        fade = 1.0 - k / (frames + 1)
        for f in range(n - 1, k - 1, -1):  # out[k:] = max(out[k:], fade * mask[:-k])
            if mask[f - k]:
                out[f] = max(out[f], fade)
        for f in range(n - k):  # out[:-k] = max(out[:-k], fade * mask[k:])
            if mask[f + k]:
                out[f] = max(out[f], fade)
