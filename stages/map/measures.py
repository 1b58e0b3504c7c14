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
from .geometry import segment_points
from .mapping import Mapping, load_preset, resolve

__all__ = ["MEASURED", "mapping_measures", "planted_sliding"]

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


def _error_table(source: Motion, mapping: Mapping, rig_motion: Motion, source_points: np.ndarray | None,
                 rig_points: np.ndarray | None) -> tuple[list[str], np.ndarray]:
    """The measured bones both motions have, and their angles ``(F, M)`` in degrees."""
    src_bones, src_starts, src_ends, src_weights = _measured(mapping)
    rig_bones, rig_starts, rig_ends, rig_weights = _measured(_rig_mapping(rig_motion.skeleton))
    bones = [bone for bone in rig_bones if bone in src_bones]
    if not bones:
        return bones, np.zeros((source.num_frames, 0))
    ours = np.array([src_bones.index(bone) for bone in bones], dtype=np.intp)
    theirs = np.array([rig_bones.index(bone) for bone in bones], dtype=np.intp)
    src = np.ascontiguousarray(world_positions(source) if source_points is None else source_points, dtype=np.float64)
    rig_pos = np.ascontiguousarray(world_positions(rig_motion) if rig_points is None else rig_points, dtype=np.float64)
    degrees = np.empty((len(src), len(bones)))
    _direction_degrees(src, src_starts[ours], src_ends[ours], src_weights[ours], rig_pos, rig_starts[theirs], rig_ends[theirs], rig_weights[theirs], degrees)
    return bones, degrees


@per_object()
def _rig_mapping(skeleton: Skeleton) -> Mapping:
    """The rig's own mapping of a rig skeleton (worked out once per skeleton)."""
    return resolve(load_preset("rig18"), skeleton)


@per_object(maxsize=64)
def _measured(mapping: Mapping) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The measured bones a mapping has, in :data:`MEASURED` order, with each one's start point
    ``(M,)``, end points ``(M, E)`` and their weights ``(M, E)`` among the world points (as
    :func:`~.geometry.bone_segments` gathers them; the spine runs from the hips to the neck)."""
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
def _direction(points, f, starts, ends, weights, m):  # type: ignore[no-untyped-def]
    """Bone ``m``'s direction on frame ``f``: from point ``starts[m]`` to the mean of points
    ``ends[m]`` weighted by ``weights[m]`` (zero weights unused; the tables are read in place)."""
    start = starts[m]
    x = y = z = 0.0
    for e in range(ends.shape[1]):
        w = weights[m, e]
        if w != 0.0:
            p = ends[m, e]
            x += points[f, p, 0] * w
            y += points[f, p, 1] * w
            z += points[f, p, 2] * w
    return x - points[f, start, 0], y - points[f, start, 1], z - points[f, start, 2]


@njit(cache=True, nogil=True)
def _direction_degrees(src, src_starts, src_ends, src_weights, rig, rig_starts, rig_ends, rig_weights, out):  # type: ignore[no-untyped-def]
    """``out[f, m]``: the angle in degrees between measured bone ``m``'s source direction (among
    the source points ``src``) and the rig's (among ``rig``)."""
    for f in range(src.shape[0]):
        for m in range(out.shape[1]):
            a0, a1, a2 = _direction(src, f, src_starts, src_ends, src_weights, m)
            b0, b1, b2 = _direction(rig, f, rig_starts, rig_ends, rig_weights, m)
            cos = (a0 * b0 + a1 * b1 + a2 * b2) / max(math.sqrt((a0 * a0 + a1 * a1 + a2 * a2) * (b0 * b0 + b1 * b1 + b2 * b2)), 1e-12)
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
                     planted: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """The quality measures of a mapped clip, for ``report.json`` (``source_points``: the source's
    :func:`world_positions`; ``planted``: side -> the frames its source foot is planted; both
    worked out here when the caller does not have them)."""
    src_points = world_positions(source) if source_points is None else source_points
    rig_points, rig_rot = world_points(rig_motion)
    skeleton = rig_motion.skeleton
    rig_pos = rig_points[:, : skeleton.num_joints]
    bones, degrees = _error_table(source, mapping, rig_motion, src_points, rig_points)
    means, maxes = degrees.mean(axis=0).tolist(), degrees.max(axis=0).tolist()  # (M,) each
    names = skeleton.names
    dt = float(source.frame_time_s)
    sliding: dict[str, dict[str, Any]] = {}
    lowest = np.inf
    for side in ("left", "right"):
        start = mapping.start(f"{side}_foot")
        foot = names.index(f"{side}_foot")
        soles = sole_height_of(rig, side, rig_pos[:, foot], rig_rot[:, foot])
        lowest = min(lowest, float(soles.min()))
        if start is None:
            continue
        on = planted_frames(src_points[:, start], dt) if planted is None or side not in planted else planted[side]
        sliding[side] = {
            "source_cm_s": round(planted_sliding(src_points[:, start], on, dt), 3),
            "rig_cm_s": round(planted_sliding(rig_pos[:, foot], on, dt), 3),
            "planted_frames": int(on.sum()),
            # How high the planted foot's lowest sole corner is above the floor (mm): the median
            # over the planted frames, and the 90th percentile.
            "sole_height_mm": {"median": round(1000.0 * percentile(soles[on], 50.0), 2), "p90": round(1000.0 * percentile(soles[on], 90.0), 2)}
            if on.any() else None,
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
