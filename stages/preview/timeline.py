"""The series the clip's report plots, computed from the motions and the track stage's trace.

``timeline(...)`` returns JSON values (written as ``preview/timeline.json``)::

    {"t": [s, ...],                                 the sample times (at most ``max_points``)
     "hip_height_m": {"simulated": [...], "reference": [...]},
     "segment_error_m": {segment: [...]},           mean distance of its joints from the
                                                    reference's, relative to the hip (m)
     "root_assist_n": [...] or null,               the root assist's force (N); and its parts,
     "root_assist_vertical_n": [...],               when the trace has them
     "root_assist_horizontal_n": [...],
     "body_weight_n": N or null,                    the character's weight, for the plot's line
     "level": [1|2|3, ...] or null,
     "contacts": [{"bone": name, "start": s, "end": s}, ...],   bones other than the feet on the ground
     "foot_contacts": [{"bone": ..., "start": s, "end": s}, ...],
     "perturbations": [{"time": s, "duration": s, "body": name, "force": [x, y, z]}, ...],
     "fall": null or {"t": s, "direction": ..., "rebraced": [{"t": s, "reference": name}, ...]}}

Positions are mocap's (+Y up, meters).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from mocap.pipeline.artifacts import Trace
from mocap.pipeline.conventions import SEGMENTS
from mocap.pipeline.kinematics import world_positions
from mocap.pipeline.motion import Motion

__all__ = ["timeline", "level_at"]

_FEET = ("left_foot", "right_foot")


def _sample(values: np.ndarray, rows: np.ndarray) -> list[float]:
    return [round(float(v), 4) for v in values[rows]]


def _trace_rows(trace: Trace, times: np.ndarray) -> np.ndarray:
    return np.clip(np.round(times / trace.dt_s).astype(int), 0, trace.rows - 1)


def level_at(trace: Trace | None, times: np.ndarray) -> np.ndarray | None:
    """The tracking level ``(N,)`` at each of ``times`` (seconds), or ``None`` without a trace."""
    if trace is None or "level" not in trace.series:
        return None
    return np.asarray(trace.series["level"])[_trace_rows(trace, times)].astype(int)


def _intervals(flags: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """``(start, end)`` seconds of each run of True in ``flags``."""
    padded = np.concatenate([[False], flags.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(round(float(a * dt), 4), round(float(b * dt), 4)) for a, b in zip(edges[::2], edges[1::2])]


def timeline(simulated: Motion, reference: Motion | None, trace: Trace | None, tracking: Mapping[str, Any] | None, *, max_points: int = 600) -> dict[str, Any]:
    frames = simulated.num_frames
    dt = float(simulated.frame_time_s)
    rows = np.unique(np.linspace(0, frames - 1, min(frames, max_points)).round().astype(int))
    times = rows * dt
    sim = world_positions(simulated)
    names = list(simulated.skeleton.names)
    out: dict[str, Any] = {"t": [round(float(t), 4) for t in times]}
    hip = {"simulated": _sample(sim[:, 0, 1], rows)}
    errors: dict[str, list[float]] = {}
    if reference is not None and reference.num_frames == frames and list(reference.skeleton.names) == names:
        ref = world_positions(reference)
        hip["reference"] = _sample(ref[:, 0, 1], rows)
        distance = np.linalg.norm((sim - sim[:, :1]) - (ref - ref[:, :1]), axis=-1)  # (F, J)
        for segment, bones in SEGMENTS.items():
            columns = [names.index(b) for b in bones if b in names and b != "hip"]
            if columns:
                errors[segment] = _sample(distance[:, columns].mean(axis=1), rows)
    out["hip_height_m"] = hip
    out["segment_error_m"] = errors
    out["root_assist_n"] = None
    out["level"] = None
    out["contacts"] = []
    out["foot_contacts"] = []
    if trace is not None:
        trace_rows = _trace_rows(trace, times)
        if "assist_force_n" in trace.series:
            out["root_assist_n"] = [round(float(v), 2) for v in np.asarray(trace.series["assist_force_n"])[trace_rows]]
            for part in ("vertical", "horizontal"):
                if f"assist_{part}_n" in trace.series:
                    out[f"root_assist_{part}_n"] = [round(float(v), 2) for v in np.asarray(trace.series[f"assist_{part}_n"])[trace_rows]]
        levels = level_at(trace, times)
        if levels is not None:
            out["level"] = levels.tolist()
        if "ground_contact" in trace.series:
            contact = np.asarray(trace.series["ground_contact"])
            for k, bone in enumerate(trace.columns.get("ground_contact", ())):
                key = "foot_contacts" if bone in _FEET else "contacts"
                out[key].extend({"bone": bone, "start": a, "end": b} for a, b in _intervals(contact[:, k], trace.dt_s))
    tracking = dict(tracking or {})
    out["perturbations"] = list(tracking.get("perturbations", []))
    out["fall"] = tracking.get("fall")
    out["body_weight_n"] = tracking.get("body_weight_n")
    return out
