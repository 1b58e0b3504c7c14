"""Phase 5 of the retarget, and the rig's soles: where a clamped joint keeps a planted foot off its
mark the body slides over to put it back, and a foot still through the floor lifts the body.

Shapes: ``F`` frames, ``B`` rig bones.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .inputs import RetargetInputs

__all__ = ["sole_points", "sole_height", "sole_height_of", "correct_feet"]


def sole_points(rig: Rig, side: str) -> np.ndarray:
    """The four bottom corners of the rig's foot box ``(4, 3)`` in the foot's frame (read-only)."""
    return _soles(rig)[side]


@per_object()
def _soles(rig: Rig) -> dict[str, np.ndarray]:
    out = {side: _sole_points(rig, side) for side in ("left", "right")}
    for corners in out.values():
        corners.setflags(write=False)
    return out


def _sole_points(rig: Rig, side: str) -> np.ndarray:
    shape = rig.bone(f"{side}_foot").shape
    if shape is None or shape.half_extents_m is None:
        end = rig.bone(f"{side}_foot").end_m or (0.0, -0.05, 0.1)
        return np.array([end, (end[0], end[1], -0.3 * end[2])])
    c, h = np.array(shape.center_m), np.array(shape.half_extents_m)
    return np.array([c + np.array([sx * h[0], -h[1], sz * h[2]]) for sx in (-1, 1) for sz in (-1, 1)])


def sole_height(rig: Rig, side: str, ankle: np.ndarray, foot_world: np.ndarray) -> np.ndarray:
    """Height ``(F,)`` of the lowest sole corner with the ankle at ``ankle`` ``(F, 3)`` and the
    foot turned by ``foot_world`` ``(F, 3, 3)``."""
    out = np.empty(len(ankle))
    _sole_heights(np.ascontiguousarray(foot_world, dtype=np.float64), sole_points(rig, side), np.ascontiguousarray(ankle, dtype=np.float64), out)
    return out


def sole_height_of(rig: Rig, side: str, ankle: np.ndarray, foot_rotation: np.ndarray) -> np.ndarray:
    """:func:`sole_height` with the foot turned by unit quaternions ``foot_rotation`` ``(F, 4)``
    (the vertical row of their matrices, as :func:`~mocap.pipeline.rotations.to_matrix` has it)."""
    out = np.empty(len(ankle))
    _sole_heights_q(np.ascontiguousarray(foot_rotation, dtype=np.float64), sole_points(rig, side), np.ascontiguousarray(ankle, dtype=np.float64), out)
    return out


@njit(cache=True, nogil=True)
def _sole_heights_q(q, soles, ankle, out):  # type: ignore[no-untyped-def]
    for f in range(q.shape[0]):
        w, x, y, z = q[f, 0], q[f, 1], q[f, 2], q[f, 3]
        row = (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x))
        low = math.inf
        for c in range(soles.shape[0]):
            low = min(low, row[0] * soles[c, 0] + row[1] * soles[c, 1] + row[2] * soles[c, 2])
        out[f] = ankle[f, 1] + low


@njit(cache=True, nogil=True)
def _sole_heights(foot_world, soles, ankle, out):  # type: ignore[no-untyped-def]
    for f in range(foot_world.shape[0]):
        low = math.inf
        for c in range(soles.shape[0]):
            y = 0.0
            for j in range(3):
                y += foot_world[f, 1, j] * soles[c, j]
            low = min(low, y)
        out[f] = ankle[f, 1] + low


def correct_feet(inputs: RetargetInputs, root: np.ndarray, ankles: np.ndarray, joint_pos: np.ndarray, solved: np.ndarray) -> np.ndarray:
    """The root ``(F, 3)`` moved so that planted feet reach their marks ``ankles`` ``(F, 2, 3)``
    (left, right) as well as the projected rig allows (``joint_pos`` ``(F, B, 3)``, world
    rotations ``solved`` ``(F, B, 4)``), easing in and out over a tenth of a second, and lifted
    where a sole is still below the floor."""
    frames = len(root)
    shift = np.zeros((frames, 3))
    weight_sum = np.zeros(frames)
    sole = np.full(frames, np.inf)
    for n, side in enumerate(("left", "right")):
        foot = inputs.index[f"{side}_foot"]
        ankle = joint_pos[:, foot]
        weight = inputs.eased[side]
        miss = ankles[:, n] - ankle
        shift[:, [0, 2]] += weight[:, None] * miss[:, [0, 2]]
        weight_sum += weight
        sole = np.minimum(sole, sole_height_of(inputs.rig, side, ankle, solved[:, foot]))
    root = root + shift / np.maximum(weight_sum, 1.0)[:, None]
    return root + np.maximum(0.0, -sole)[:, None] * np.array([0.0, 1.0, 0.0])
