"""How faithful a mapped motion is to its source: bone directions, foot sliding, foot height."""

from __future__ import annotations

from typing import Any

import numpy as np

from mocap.pipeline.contact import percentile
from mocap.pipeline.contact import planted as planted_frames
from mocap.pipeline.kinematics import world_points, world_positions
from mocap.pipeline.memo import per_object
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig
from mocap.pipeline.skeleton import Skeleton

from .feet import sole_height_of
from .geometry import Segments, bone_segments
from .mapping import Mapping, load_preset, resolve

__all__ = ["MEASURED", "direction_errors", "mapping_measures", "planted_sliding"]

#: The bones whose world directions are compared; "spine" runs from the hips to the neck.
MEASURED = (
    "spine",
    "neck",
    "left_upper_arm",
    "left_lower_arm",
    "right_upper_arm",
    "right_lower_arm",
    "left_upper_leg",
    "left_lower_leg",
    "right_upper_leg",
    "right_lower_leg",
)


def _directions(mapping: Mapping, points: np.ndarray, segments: Segments | None = None) -> dict[str, np.ndarray]:
    segments = bone_segments(mapping, points) if segments is None else segments
    out = {b: segments[b][1] - segments[b][0] for b in MEASURED if b in segments}
    hip, neck = mapping.start("hip"), mapping.start("neck")
    if hip is not None and neck is not None:
        out["spine"] = points[..., neck, :] - points[..., hip, :]
    return out


def direction_errors(source: Motion, mapping: Mapping, rig_motion: Motion, source_points: np.ndarray | None = None,
                     rig_points: np.ndarray | None = None, source_segments: Segments | None = None) -> dict[str, np.ndarray]:
    """Angle ``(F,)`` in degrees between each measured rig bone and its source counterpart
    (``source_points``, ``rig_points``: the two motions' :func:`world_positions`, when the caller
    has them)."""
    bones, degrees = _error_table(source, mapping, rig_motion, source_points, rig_points, source_segments)
    return {bone: degrees[:, m] for m, bone in enumerate(bones)}


def _error_table(source: Motion, mapping: Mapping, rig_motion: Motion, source_points: np.ndarray | None, rig_points: np.ndarray | None,
                 source_segments: Segments | None) -> tuple[list[str], np.ndarray]:
    """The measured bones both motions have, and their angles ``(F, M)`` in degrees."""
    rig_mapping = _rig_mapping(rig_motion.skeleton)
    src = _directions(mapping, world_positions(source) if source_points is None else source_points, source_segments)
    ours = _directions(rig_mapping, world_positions(rig_motion) if rig_points is None else rig_points)
    bones = [bone for bone in MEASURED if bone in src and bone in ours]
    if not bones:
        return bones, np.zeros((source.num_frames, 0))
    a, b = np.stack([src[bone] for bone in bones], axis=-2), np.stack([ours[bone] for bone in bones], axis=-2)  # (F, M, 3)
    cos = np.einsum("fmi,fmi->fm", a, b) / np.maximum(np.sqrt(np.einsum("fmi,fmi->fm", a, a) * np.einsum("fmi,fmi->fm", b, b)), 1e-12)
    return bones, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@per_object()
def _rig_mapping(skeleton: Skeleton) -> Mapping:
    """The rig's own mapping of a rig skeleton (worked out once per skeleton)."""
    return resolve(load_preset("rig18"), skeleton)


def planted_sliding(ankle: np.ndarray, planted: np.ndarray, frame_time_s: float) -> float:
    """Mean horizontal speed (cm/s) of ``ankle`` ``(F, 3)`` between consecutive planted frames."""
    both = planted[1:] & planted[:-1]
    if not both.any():
        return 0.0
    step = np.diff(ankle[:, [0, 2]], axis=0)
    speed = np.sqrt(np.einsum("fi,fi->f", step, step)) / frame_time_s
    return float(100.0 * speed[both].mean())


def mapping_measures(source: Motion, mapping: Mapping, rig_motion: Motion, rig: Rig, *, source_points: np.ndarray | None = None,
                     planted: dict[str, np.ndarray] | None = None, source_segments: Segments | None = None) -> dict[str, Any]:
    """The quality measures of a mapped clip, for ``report.json`` (``source_points``: the source's
    :func:`world_positions`; ``planted``: side -> the frames its source foot is planted; both
    worked out here when the caller does not have them)."""
    src_points = world_positions(source) if source_points is None else source_points
    rig_points, rig_rot = world_points(rig_motion)
    skeleton = rig_motion.skeleton
    rig_pos = rig_points[:, : skeleton.num_joints]
    bones, degrees = _error_table(source, mapping, rig_motion, src_points, rig_points, source_segments)
    means, maxes = degrees.mean(axis=0).tolist(), degrees.max(axis=0).tolist()  # (M,) each
    names = skeleton.names
    dt = float(source.frame_time_s)
    sliding: dict[str, dict[str, float]] = {}
    lowest = np.inf
    for side in ("left", "right"):
        start = mapping.start(f"{side}_foot")
        foot = names.index(f"{side}_foot")
        lowest = min(lowest, float(sole_height_of(rig, side, rig_pos[:, foot], rig_rot[:, foot]).min()))
        if start is None:
            continue
        on = planted_frames(src_points[:, start], dt) if planted is None or side not in planted else planted[side]
        sliding[side] = {
            "source_cm_s": round(planted_sliding(src_points[:, start], on, dt), 3),
            "rig_cm_s": round(planted_sliding(rig_pos[:, foot], on, dt), 3),
            "planted_frames": int(on.sum()),
        }
    return {
        "direction_error_deg": {
            "mean": round(float(degrees.mean()), 3) if degrees.size else None,
            "p95": round(percentile(degrees.ravel(), 95.0), 3) if degrees.size else None,
            "max": round(float(degrees.max()), 3) if degrees.size else None,
            "per_bone": {b: {"mean": round(means[m], 3), "max": round(maxes[m], 3)} for m, b in enumerate(bones)},
        },
        "stance_sliding": sliding,
        "lowest_foot_m": round(lowest, 4),
    }
