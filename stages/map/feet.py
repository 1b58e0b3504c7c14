"""Phase 5 of the retarget, and the rig's soles: where a clamped joint keeps a planted foot off its
mark the body slides over to put it back; a planted foot's sole is put on the floor (the body
moves down or up by its height, and between planted frames by the line from one move to the next),
and a foot still through the floor lifts the body.

A planted foot that hovers is the source's: its actor's marker sat above the sole, or its
skeleton's feet are shorter than the rig's. Played as it is, the simulated body stands its
planted foot on the floor, a centimetre or two lower than its reference, and whatever holds the
pelvis to the reference carries that difference all stance long.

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
        out[f] = ankle[f, 1] + _lowest_corner(q[f, 0], q[f, 1], q[f, 2], q[f, 3], soles)


@njit(cache=True, nogil=True)
def _lowest_corner(w, x, y, z, soles):  # type: ignore[no-untyped-def]
    """The lowest height of the sole corners ``soles`` ``(C, 3)`` below the ankle, the foot turned
    by ``(w, x, y, z)`` (the vertical row of its matrix, as rotations.to_matrix has it)."""
    return _lowest((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), soles)


@njit(cache=True, nogil=True)
def _lowest(row, soles):  # type: ignore[no-untyped-def]
    """The lowest height of the sole corners ``soles`` ``(C, 3)`` below the ankle, ``row`` the
    vertical row of the foot's rotation matrix."""
    low = math.inf
    for c in range(soles.shape[0]):
        low = min(low, row[0] * soles[c, 0] + row[1] * soles[c, 1] + row[2] * soles[c, 2])
    return low


@njit(cache=True, nogil=True)
def _sole_heights(foot_world, soles, ankle, out):  # type: ignore[no-untyped-def]
    for f in range(foot_world.shape[0]):
        out[f] = ankle[f, 1] + _lowest((foot_world[f, 1, 0], foot_world[f, 1, 1], foot_world[f, 1, 2]), soles)


def correct_feet(inputs: RetargetInputs, root: np.ndarray, ankles: np.ndarray, joint_pos: np.ndarray, solved: np.ndarray) -> np.ndarray:
    """The root ``(F, 3)`` moved so that planted feet reach their marks ``ankles`` ``(F, 2, 3)``
    (left, right) as well as the projected rig allows (``joint_pos`` ``(F, B, 3)``, world
    rotations ``solved`` ``(F, B, 4)``), easing in and out over a tenth of a second; moved down
    (or up) so that the lower planted sole is on the floor, and between planted frames by the line
    from one frame's move to the next's; and lifted where a sole is still below the floor."""
    soles = _soles(inputs.rig)
    out = np.empty_like(root)
    _correct_feet(root, ankles, joint_pos, solved, np.array([inputs.index["left_foot"], inputs.index["right_foot"]], dtype=np.int64),
                  np.stack((inputs.eased["left"], inputs.eased["right"])), soles["left"], soles["right"], out)
    return out


@njit(cache=True, nogil=True)
def _correct_feet(root, ankles, joint_pos, solved, feet, eased, soles_left, soles_right, out):  # type: ignore[no-untyped-def]
    """:func:`correct_feet` into ``out`` (``feet``: the two foot bones; ``eased`` ``(2, F)``: the
    feet's eased planted masks, 1 where a foot is planted)."""
    frames = root.shape[0]
    lowest = np.empty(frames)  # the lower sole's height
    down = np.full(frames, np.nan)  # the lower fully planted sole's height, where a foot is
    for f in range(frames):
        shift_x = shift_z = weight_sum = 0.0
        sole = planted_sole = math.inf
        for n in range(2):
            b = feet[n]
            weight = eased[n, f]
            shift_x += weight * (ankles[f, n, 0] - joint_pos[f, b, 0])
            shift_z += weight * (ankles[f, n, 2] - joint_pos[f, b, 2])
            weight_sum += weight
            low = joint_pos[f, b, 1] + _lowest_corner(solved[f, b, 0], solved[f, b, 1], solved[f, b, 2], solved[f, b, 3], soles_left if n == 0 else soles_right)
            sole = min(sole, low)
            if weight >= 1.0:
                planted_sole = min(planted_sole, low)
        weight_sum = max(weight_sum, 1.0)
        out[f, 0] = root[f, 0] + shift_x / weight_sum
        out[f, 2] = root[f, 2] + shift_z / weight_sum
        lowest[f] = sole
        if planted_sole < math.inf:
            down[f] = planted_sole
    # Between planted frames the body moves by the line from the last planted frame's to the next
    # one's (held before the first and after the last): the feet land on the floor, the flight
    # of a run or a jump keeps its arc.
    last = -1
    for f in range(frames + 1):
        if f < frames and math.isnan(down[f]):
            continue
        if f == frames and last < 0:
            break
        begin = down[last] if last >= 0 else (down[f] if f < frames else 0.0)
        end = down[f] if f < frames else begin
        for g in range(last + 1, f):
            u = (g - last) / (f - last) if last >= 0 and f < frames else 0.0
            down[g] = begin + (end - begin) * u
        last = f
    for f in range(frames):
        move = -down[f] if not math.isnan(down[f]) else 0.0
        out[f, 1] = root[f, 1] + max(move, -lowest[f])  # and never a sole under the floor
