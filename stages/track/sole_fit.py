"""The soles fitted to the capture's feet: each foot's box moved under the ankle as the reference's
planted foot stands on the floor.

A capture's foot bone runs from the ankle to the toes; how it is turned about that line, and how
far that line is from the sole, is the skeleton's convention, not the foot's. Mapped onto the
rig, the reference's planted feet stand 4 to 8 degrees rolled and 1 to 3 degrees pitched on the
corpus's walks, each on a corner or an edge of the rig's box sole (the map stage puts the lowest
corner on the floor), their ankles that much higher and their contact off to one side. The
simulated foot cannot stand on a corner under the body's weight: it lies flat, its ankle 5 to 15
mm lower than the reference's, and the pelvis over it sagged 3 to 6 mm below its reference,
which the root assist held up (0.06 to 0.14 of the body weight in single stance on the real
walks).

So before a run each foot's box is moved, not turned, to where a box lying flat under the
reference's ankle would be with the foot at its median planted orientation: its centre as far
below the ankle along the world's up, and as far ahead, as the rig's box is below and ahead of
the ankle of a flat foot, and lower still by how much higher that ankle stands over the box's
lowest corner than over the flat box's sole. Over the corpus (``README.md``) this tracked better
than lowering the box along its own normal (the contact then stays under the ankle, not where
the reference's foot touches) and than turning it to lie flat at that orientation. A foot
planted for less than ``min_planted_s``, or whose median tilt is under ``min_tilt_deg`` (the
rig's own motions) or over ``max_tilt_deg`` (a foot on its toes, or a mapping gone wrong), keeps
its box.

Frames: MuJoCo's (+Z up). The model's ``geom_pos`` of the feet's boxes changes; the loop puts it
back when the run ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .body import Character
from .contacts import FEET
from .reference import Reference

__all__ = ["SoleFit", "box_corners", "fit_soles"]


@dataclass(frozen=True)
class SoleFit:
    """Each foot's move of its box (m, in the foot body's frame), how much of it is the drop (m)
    and the reference foot's median planted tilt (degrees; None for a foot planted too briefly
    to tell)."""

    moves_m: tuple[np.ndarray, np.ndarray]
    lifts_m: tuple[float, float]
    tilts_deg: tuple[float | None, float | None]

    def report(self) -> dict[str, dict[str, object]]:
        """Per foot: the reference's median planted tilt (degrees) and how far its box went down (mm)."""
        return {name: {"tilt_deg": None if tilt is None else round(tilt, 2), "lowered_mm": round(lift * 1000.0, 2)}
                for name, tilt, lift in zip(FEET, self.tilts_deg, self.lifts_m)}

    def apply(self, character: Character) -> None:
        """Move the feet's boxes of ``character.model``."""
        model = character.model
        for name, move in zip(FEET, self.moves_m):
            model.geom_pos[character.geom_of(name)] += move


def _sole_up(model: mujoco.MjModel, box: int) -> np.ndarray:
    """The box's normal (its thinnest axis) toward the ankle, in the foot body's frame ``(3,)``."""
    unit = np.zeros(3)
    unit[int(np.argmin(model.geom_size[box]))] = 1.0
    up = np.zeros(3)
    mujoco.mju_rotVecQuat(up, unit, model.geom_quat[box])
    return -up if up @ model.geom_pos[box] > 0 else up  # the box hangs below the ankle


def box_corners(model: mujoco.MjModel, box: int) -> np.ndarray:
    """The box's corners in the foot body's frame ``(8, 3)``."""
    half = model.geom_size[box]
    corners = np.array([[sx * half[0], sy * half[1], sz * half[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    turn = np.zeros(9)
    mujoco.mju_quat2Mat(turn, model.geom_quat[box])
    return np.asarray(model.geom_pos[box] + corners @ turn.reshape(3, 3).T)


def fit_soles(character: Character, reference: Reference, planted: np.ndarray, *, min_planted_s: float = 0.2, min_tilt_deg: float = 0.5,
              max_tilt_deg: float = 20.0, max_lift_m: float = 0.03) -> SoleFit:
    """Where to move each foot's box for ``reference``; ``planted`` ``(T, 2)``: the ticks each
    foot's reference is planted (left, right)."""
    model = character.model
    moves: list[np.ndarray] = []
    lifts: list[float] = []
    tilts: list[float | None] = []
    for n, name in enumerate(FEET):
        ticks = np.flatnonzero(planted[:, n])
        if len(ticks) * reference.dt < min_planted_s:
            moves.append(np.zeros(3))
            lifts.append(0.0)
            tilts.append(None)
            continue
        foot = character.body_id(name)
        w, x, y, z = (reference.body_quat[ticks, foot - 1, i] for i in range(4))
        # the world's up in the foot's frame: the third row of the foot's rotation matrix
        up = np.median(np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=1), axis=0)
        up /= np.linalg.norm(up)
        box = character.geom_of(name)
        sole_up = _sole_up(model, box)
        tilt = math.degrees(math.acos(float(np.clip(sole_up @ up, -1.0, 1.0))))
        tilts.append(tilt)
        if not min_tilt_deg <= tilt <= max_tilt_deg:
            moves.append(np.zeros(3))
            lifts.append(0.0)
            continue
        # The ankle over the box's lowest corner with the foot at its median tilt, and over the
        # flat box's sole.
        over_lowest = float(np.max(-(box_corners(model, box) @ up)))
        flat = float(-(sole_up @ model.geom_pos[box])) + float(np.min(model.geom_size[box]))
        lift = float(np.clip(over_lowest - flat, 0.0, max_lift_m))
        # The box's centre turned with the foot's tilt taken out (the smallest turn from the box's
        # normal to the world's up), about the ankle, then dropped along that up.
        turn = np.zeros(4)
        axis = np.cross(sole_up, up)
        sine = float(np.linalg.norm(axis))
        centre = model.geom_pos[box].copy()
        if sine > 1e-12:
            mujoco.mju_axisAngle2Quat(turn, axis / sine, math.atan2(sine, float(sole_up @ up)))
            mujoco.mju_rotVecQuat(centre, model.geom_pos[box].copy(), turn)
        moves.append(centre - lift * up - model.geom_pos[box])
        lifts.append(lift)
    return SoleFit(moves_m=(moves[0], moves[1]), lifts_m=(lifts[0], lifts[1]), tilts_deg=(tilts[0], tilts[1]))
