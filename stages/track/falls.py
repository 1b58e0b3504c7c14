"""Level 3: a tracked fall.

The pose the body had when balance was lost is blended into the falling reference of its
direction (eq. 5, M = M_s (1 - h) + M_r h, per hinge angle: the slerp of each one-axis rotation)
and tracked with softened servos. A body that goes over another way than it started to (a push
from the front stops the walk, then the body tips forward out of its crouch) braces again: once
the trunk leans ``rebrace_deg`` toward a direction not braced for yet, the current pose is blended
into that direction's falling reference. Two seconds into the fall the servos relax: the body
lies down rather than holding itself up on its arms.

Shapes: ``D`` hinge DOFs, ``T`` control ticks.
"""

from __future__ import annotations

import math

import numpy as np

from .balance import way
from .levels import Levels

__all__ = ["TrackedFall", "fall_gains"]


class TrackedFall:
    """A tracked fall from ``tick`` toward ``direction``'s falling reference (``falls``:
    direction -> hinge targets ``(T, D)``); ``heading``: forward and left at the fall's start."""

    def __init__(self, falls: dict[str, np.ndarray], direction: str, tick: int, pose: np.ndarray,
                 heading: tuple[np.ndarray, np.ndarray], rebrace_deg: float) -> None:
        self._falls = falls
        self.braced = [direction]  # the directions braced for, in order
        self._tick, self._target, self._from = tick, falls[direction], pose
        self._heading = heading
        self._rebrace_sin = math.sin(math.radians(rebrace_deg)) if rebrace_deg > 0 else math.inf

    def rebrace(self, trunk_up: np.ndarray, tick: int, pose: np.ndarray) -> str | None:
        """Brace for the direction the trunk's up axis ``trunk_up`` ``(3,)`` leans toward, once it
        leans far enough that way and that way is not braced for yet; returns it, or None."""
        tipping, lean = way(trunk_up, *self._heading)
        if lean < self._rebrace_sin or tipping in self.braced:
            return None
        self.braced.append(tipping)
        self._tick, self._target, self._from = tick, self._falls[tipping], pose.copy()
        return tipping

    def targets(self, tick: int, dt: float, blend_s: float) -> np.ndarray:
        """The hinge targets ``(D,)`` for ``tick``: smoothstep-blended over ``blend_s`` seconds."""
        since = tick - self._tick
        h = min(1.0, since * dt / max(blend_s, 1e-6))
        h = h * h * (3.0 - 2.0 * h)
        return self._from * (1.0 - h) + self._target[min(since, self._target.shape[0] - 1)] * h


def fall_gains(kp: np.ndarray, kd: np.ndarray, fall_style: str, levels: Levels) -> tuple[np.ndarray, np.ndarray]:
    """The servos' gains ``(D,)`` at level 3: limp for a ragdoll (a little damping left), softened
    to ``fall_stiffness`` for a tracked fall, whose protective pose is still held firmly."""
    if fall_style == "ragdoll":
        return np.zeros_like(kp), 0.02 * kd
    return kp * levels.fall_stiffness, kd * math.sqrt(levels.fall_stiffness)


def relaxed(since_fall_s: float, levels: Levels) -> float | None:
    """The gains' multiple ``since_fall_s`` seconds into a tracked fall: from
    ``fall_relax_after_s`` on, down to ``fall_relax_to`` over a second; None before."""
    late = since_fall_s - levels.fall_relax_after_s
    if late <= 0:
        return None
    return max(levels.fall_relax_to, 1.0 - late)
