"""Typed artifacts the built-in stages hand each other, beyond the engine's own
(:mod:`mocap.pipeline.kinds`). Kept apart from the stages so that reading one does not import
the stage that makes it (the map stage loads compiled kernels).

:data:`CLIP_MAPPING`: the map stage's hand-off, how one clip was mapped.

The export stage puts a rig motion back onto the source skeleton (``skeleton = "source"``) or
onto a character (``"target"``); for that it needs what the map stage decided, exactly: the
source joints of each rig bone, the standing reference the turns were measured from, the leading
reference-pose frames dropped, the rig and the scale mode. :class:`ClipMapping` holds these, is
stored in the cache as JSON facts and arrays (never pickled), and is reached as
``CLIP_MAPPING.of(inputs)``. The ``mapping`` report (report.json) is what users read; this is
what code reads.
"""

from __future__ import annotations

from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from mocap.pipeline.artifacts import register_artifact
from mocap.pipeline.conventions import RIG_BONES
from mocap.pipeline.errors import MocapError, StageError
from mocap.pipeline.kinds import Kind
from mocap.pipeline.rotations import AnyArray
from mocap.pipeline.skeleton import Skeleton

if TYPE_CHECKING:
    from mocap.stages.map.mapping import Mapping
    from mocap.stages.map.reference import Reference

__all__ = ["CLIP_MAPPING", "ClipMapping"]


@dataclass(frozen=True, kw_only=True)
class ClipMapping:
    """How the map stage mapped one clip.

    Attributes:
        mapping: the source joints of each rig bone (indices into ``joint_names``).
        joint_names: the source skeleton's joint names it was made for, in order; a skeleton
            that differs is refused by :meth:`for_skeleton`.
        reference: the standing reference the source's turns were measured from.
        dropped_leading_frames: reference-pose frames dropped from the start of the clip.
        rig: the rig mapped onto (``stages.map.rig``).
        scale_to_source: whether the rig took the source's size (``scale = "source"``).
    """

    mapping: Mapping
    joint_names: tuple[str, ...]
    reference: Reference
    dropped_leading_frames: int
    rig: str
    scale_to_source: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        if self.dropped_leading_frames < 0:
            raise MocapError(f"clip mapping: expected dropped_leading_frames >= 0, got {self.dropped_leading_frames}")
        joints = len(self.joint_names)
        used = [j for chain in self.mapping.chains.values() for j in chain] + list(self.mapping.unmapped)
        if any(not 0 <= j < joints for j in used):
            raise MocapError(f"clip mapping: joint indices must be below the skeleton's {joints} joints, got {sorted(set(used))[-1]}")
        unknown = sorted(set(self.mapping.chains) - set(RIG_BONES))
        if unknown:
            raise MocapError(f"clip mapping: invalid rig bones {unknown}. Valid names: {list(RIG_BONES)}")

    def for_skeleton(self, skeleton: Skeleton) -> Mapping:
        """The mapping, checked to be for ``skeleton`` (the source the stage after this reads)."""
        if tuple(skeleton.names) != self.joint_names:
            raise StageError(f"export: the mapping was made for a skeleton of {len(self.joint_names)} joints "
                             f"({', '.join(self.joint_names[:3])}, ...), the source has {skeleton.num_joints} ({', '.join(skeleton.names[:3])}, ...)")
        return self.mapping


CLIP_MAPPING = Kind("clip_mapping", ClipMapping, "how the map stage mapped the clip (the joints of each rig bone, the reference, the frames dropped)")


def _encode(value: ClipMapping, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    m, ref = value.mapping, value.reference
    meta.update(
        preset=m.preset, confidence=m.confidence, rest_is_reference=m.rest_is_reference,
        chains={b: list(c) for b, c in m.chains.items()}, ends={b: list(e) for b, e in m.ends.items()}, unmapped=list(m.unmapped),
        joint_names=list(value.joint_names), dropped_leading_frames=value.dropped_leading_frames, rig=value.rig,
        scale_to_source=value.scale_to_source, reference={"frame": ref.frame, "leg_m": ref.leg_m, "held": ref.held, "feet": sorted(ref.feet)},
    )
    arrays[prefix + "reference/pelvis"] = np.asarray(ref.pelvis, dtype=np.float64)
    arrays[prefix + "reference/points"] = np.asarray(ref.points, dtype=np.float64)
    for side, line in ref.feet.items():
        arrays[prefix + f"reference/feet/{side}"] = np.asarray(line, dtype=np.float64)


def _decode(prefix: str, meta: MappingABC[str, Any], arrays: MappingABC[str, AnyArray], files: MappingABC[str, bytes]) -> ClipMapping:
    from mocap.stages.map.mapping import Mapping
    from mocap.stages.map.reference import Reference

    ref = meta["reference"]
    reference = Reference(
        frame=int(ref["frame"]), pelvis=np.array(arrays[prefix + "reference/pelvis"]), leg_m=float(ref["leg_m"]),
        feet={side: np.array(arrays[prefix + f"reference/feet/{side}"]) for side in ref["feet"]},
        points=np.array(arrays[prefix + "reference/points"]), held=bool(ref["held"]),
    )
    mapping = Mapping(
        preset=str(meta["preset"]), confidence=float(meta["confidence"]), rest_is_reference=bool(meta["rest_is_reference"]),
        chains={b: tuple(int(j) for j in c) for b, c in meta["chains"].items()}, ends={b: tuple(int(j) for j in e) for b, e in meta["ends"].items()},
        unmapped=tuple(int(j) for j in meta["unmapped"]),
    )
    return ClipMapping(mapping=mapping, joint_names=tuple(meta["joint_names"]), reference=reference,
                       dropped_leading_frames=int(meta["dropped_leading_frames"]), rig=str(meta["rig"]), scale_to_source=bool(meta["scale_to_source"]))


register_artifact("clip_mapping", ClipMapping, _encode, _decode)
