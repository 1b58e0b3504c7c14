"""When a foot is planted: the one definition the map and track stages and their reports share.

A foot is **planted** on a frame when its ankle is within :data:`PLANTED_HEIGHT_M` of its low
height (the 5th percentile of its height over the clip, so that a stray frame through the floor
does not set it) and moves horizontally slower than :data:`PLANTED_SPEED_M_S`. Mocap ankles are
rarely stiller than a few cm/s, even in stance, and a heel that rises while the toes stay down
moves the ankle: a stricter test finds only a handful of stance frames in a real walk; a looser
one counts the foot's slow start of a swing.

Who uses it: ``map`` (the floor under the rig, the planted feet the legs keep on their marks, the
feet's flat line, the stance sliding of ``report.json``) and ``track`` (the stance foot skate of
``report.json``).

Shapes: ``F`` frames; points ``(F, 3)`` in the pipeline's frame (+Y up) unless ``up_axis`` says
otherwise (MuJoCo's frame is +Z up: ``up_axis=2``).
"""

from __future__ import annotations

import numpy as np

from .rotations import BoolArray, FloatArray

__all__ = ["PLANTED_SPEED_M_S", "PLANTED_HEIGHT_M", "planted", "horizontal_speed", "percentile"]

#: A planted ankle moves horizontally slower than this (m/s).
PLANTED_SPEED_M_S = 0.15
#: A planted ankle is at most this far above its low height (m).
PLANTED_HEIGHT_M = 0.04


def horizontal_speed(points: FloatArray, frame_time_s: float, *, up_axis: int = 1) -> FloatArray:
    """Horizontal speed ``(F,)`` (m/s) of points ``(F, 3)``; the first frame takes the second's."""
    from .kernels import horizontal_speed_kernel

    first, second = (k for k in range(3) if k != up_axis)
    out = np.empty(len(points))
    if len(points):
        horizontal_speed_kernel(np.asarray(points, dtype=np.float64), first, second, float(frame_time_s), out)
    return out


def percentile(values: FloatArray, q: float) -> float:
    """``np.percentile(values, q)`` (linear interpolation) of values ``(F,)``, by partial sorting."""
    from .kernels import percentile_kernel

    return float(percentile_kernel(np.asarray(values, dtype=np.float64), float(q)))


def planted(ankle: FloatArray, frame_time_s: float, *, up_axis: int = 1) -> BoolArray:
    """Frames ``(F,)`` on which a foot whose ankle is at ``ankle`` ``(F, 3)`` is planted."""
    from .kernels import planted_kernel

    out = np.zeros(len(ankle), dtype=bool)
    if len(ankle):
        first, second = (k for k in range(3) if k != up_axis)
        planted_kernel(np.asarray(ankle, dtype=np.float64), up_axis, first, second, float(frame_time_s), PLANTED_SPEED_M_S, PLANTED_HEIGHT_M, out)
    return out
