"""How faithful a mapped motion is to its source: bone directions, foot sliding, foot height."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from mocap.pipeline.contact import percentile
from mocap.pipeline.contact import planted as planted_frames
from mocap.pipeline.kinematics import world_points, world_positions
from mocap.pipeline.memo import per_object
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig
from mocap.pipeline.skeleton import Skeleton

from .feet import sole_height_of
from .geometry import Segments, bone_segments, segment_points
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


def _directions(mapping: Mapping, points: np.ndarray, segments: Segments | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The start and end points ``(F, 3)`` of each measured bone the mapping has."""
    segments = bone_segments(mapping, points) if segments is None else segments
    out = {b: segments[b] for b in MEASURED if b in segments}
    hip, neck = mapping.start("hip"), mapping.start("neck")
    if hip is not None and neck is not None:
        out["spine"] = (points[..., hip, :], points[..., neck, :])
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
    src = _directions(mapping, world_positions(source) if source_points is None else source_points, source_segments)
    rig_bones, rig_starts, rig_ends, rig_weights = _rig_measured(rig_motion.skeleton)
    bones = [bone for bone in rig_bones if bone in src]
    if not bones:
        return bones, np.zeros((source.num_frames, 0))
    rows = np.array([rig_bones.index(bone) for bone in bones], dtype=np.intp)
    a = np.stack([src[bone][1] for bone in bones], axis=-2) - np.stack([src[bone][0] for bone in bones], axis=-2)  # (F, M, 3)
    points = np.ascontiguousarray(world_positions(rig_motion) if rig_points is None else rig_points, dtype=np.float64)
    degrees = np.empty(a.shape[:2])
    _direction_degrees(a, points, rig_starts[rows], rig_ends[rows], rig_weights[rows], degrees)
    return bones, degrees


@per_object()
def _rig_measured(skeleton: Skeleton) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The measured bones of a rig skeleton, in :data:`MEASURED` order, with each one's start
    point ``(M,)``, end points ``(M, E)`` and their weights ``(M, E)`` among its world points (as
    :func:`~.geometry.bone_segments` gathers them; the spine runs from the hips to the neck)."""
    mapping = resolve(load_preset("rig18"), skeleton)
    gathered, starts, ends, weights = segment_points(mapping)
    hip, neck = mapping.start("hip"), mapping.start("neck")
    bones, rows = [], []
    for bone in MEASURED:
        if bone == "spine" and hip is not None and neck is not None:
            bones.append(bone)
            rows.append((hip, [neck] + [0] * (ends.shape[1] - 1), [1.0] + [0.0] * (ends.shape[1] - 1)))
        elif bone in gathered:
            i = gathered.index(bone)
            bones.append(bone)
            rows.append((int(starts[i]), list(ends[i]), list(weights[i])))
    return (bones, np.array([r[0] for r in rows], dtype=np.intp), np.array([r[1] for r in rows], dtype=np.intp).reshape(len(rows), -1),
            np.array([r[2] for r in rows], dtype=np.float64).reshape(len(rows), -1))


@njit(cache=True, nogil=True)
def _direction_degrees(src, points, starts, ends, weights, out):  # type: ignore[no-untyped-def]
    """``out[f, m]``: the angle in degrees between source direction ``src[f, m]`` and the rig
    bone's, from its start point to the weighted mean of its end points among ``points``."""
    for f in range(src.shape[0]):
        for m in range(src.shape[1]):
            b = [0.0, 0.0, 0.0]
            for c in range(3):
                total = 0.0
                for e in range(ends.shape[1]):
                    if weights[m, e] != 0.0:
                        total += points[f, ends[m, e], c] * weights[m, e]
                b[c] = total - points[f, starts[m], c]
            a0, a1, a2 = src[f, m, 0], src[f, m, 1], src[f, m, 2]
            cos = (a0 * b[0] + a1 * b[1] + a2 * b[2]) / max(math.sqrt((a0 * a0 + a1 * a1 + a2 * a2) * (b[0] * b[0] + b[1] * b[1] + b[2] * b[2])), 1e-12)
            out[f, m] = math.degrees(math.acos(min(max(cos, -1.0), 1.0)))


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
