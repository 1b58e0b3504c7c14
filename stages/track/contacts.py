"""The feet's contacts: grip that follows the reference, the stance feet, and the ground-contact log.

A foot grips while its reference foot is planted and slides while it swings (:class:`Grip`); in a
fall both feet grip. A stance foot (for the stance legs' setpoints) is a foot whose reference grips
and which touched the ground on the tick before; a supporting foot (for the legs' support) is one
that touched the ground within ``support_reach_s`` of its reference's gripping ticks: the heel
rolling in before the reference's foot is still, and the toes pushing off after. Each tick's ground contacts are logged per bone:
which bones touch, the deepest penetration, each bone's first touch other than the feet's, and
the head's speed when it first lands.

Frames: MuJoCo's (+Z up). Shapes: ``T`` control ticks, ``F`` = 2 feet (left, right), ``B`` bones.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .body import Character
from .reference import Reference

__all__ = ["Grip", "FootGrip", "ContactLog"]

FEET = ("left_foot", "right_foot")


@dataclass(frozen=True, kw_only=True)
class Grip:
    """Foot friction that follows the reference.

    A foot grips (``friction``) while the reference's foot is planted and slides
    (``swing_friction``) while it swings: linearly between the two as the reference foot's
    horizontal speed goes from ``planted_m_s`` to ``swinging_m_s``. A swinging foot that scuffs the
    ground then slides on instead of tripping the body (on the CMU walk 02_01 the trips made the
    tracking error 9 cm; 1.6 without them). In a fall (level 3) both feet grip.
    """

    friction: float = 1.0
    swing_friction: float = 0.2
    planted_m_s: float = 0.3
    swinging_m_s: float = 1.0
    support_reach_s: float = 0.1

    def per_tick(self, foot_speed: np.ndarray) -> np.ndarray:
        """Friction ``(T, F)`` for reference foot speeds ``(T, F)`` in m/s."""
        u = np.clip((foot_speed - self.planted_m_s) / max(self.swinging_m_s - self.planted_m_s, 1e-9), 0.0, 1.0)
        return self.friction + (self.swing_friction - self.friction) * u


class FootGrip:
    """The feet's friction over one run, from the reference feet's horizontal speeds.

    The floor's own friction is set to the lowest (a contact takes the larger of its two geoms'),
    so the foot's own decides."""

    def __init__(self, character: Character, reference: Reference, grip: Grip) -> None:
        model = character.model
        self.grip = grip
        self.feet = tuple(character.body_id(name) for name in FEET)
        dt = reference.dt
        reference_feet = reference.body_pos[:, [f - 1 for f in self.feet], :2]
        speed = np.zeros((reference.ticks, len(self.feet)))
        speed[1:] = np.linalg.norm(np.diff(reference_feet, axis=0), axis=-1) / dt
        self.friction = grip.per_tick(speed)  # (T, F)
        self._rows = self.friction.tolist()  # per tick, as floats
        self._supporting = _widened(self.friction >= grip.friction - 1e-9, int(round(grip.support_reach_s / dt))).tolist()
        self._geoms = [character.geom_of(name) for name in FEET]
        self._set: list[float] | None = None  # the frictions the feet have now
        ground = model.geom("ground").id
        model.geom_friction[ground, 0] = min(float(model.geom_friction[ground, 0]), grip.swing_friction)

    @property
    def planted(self) -> np.ndarray:
        """``(T, F)`` the ticks each foot's reference is planted (it has the full grip)."""
        return np.asarray(self.friction >= self.grip.friction - 1e-9)

    def set_on(self, model: mujoco.MjModel, tick: int) -> None:
        """Give each foot its friction for ``tick`` (the model is written only where it changes)."""
        row = self._rows[tick]
        if row != self._set:
            friction = model.geom_friction
            for geom, value, now in zip(self._geoms, row, self._set or (None,) * len(row)):
                if value != now:
                    friction[geom, 0] = value
            self._set = row

    def stance(self, tick: int, on_ground: np.ndarray) -> list[int]:
        """The stance feet at ``tick`` (0 left, 1 right): the reference's foot grips and the foot
        was on the ground the tick before (``on_ground`` ``(B,)``, that tick's log row)."""
        full = self.grip.friction - 1e-9
        row = self._rows[tick]
        stance = []
        for n, foot in enumerate(self.feet):
            if row[n] >= full and on_ground[foot - 1]:
                stance.append(n)
        return stance

    def supporting(self, tick: int, on_ground: np.ndarray) -> list[int]:
        """The feet that carry the body at ``tick`` (0 left, 1 right): on the ground the tick
        before (``on_ground`` ``(B,)``) and within ``support_reach_s`` of their reference's grip."""
        row = self._supporting[tick]
        return [n for n, foot in enumerate(self.feet) if row[n] and on_ground[foot - 1]]

    def grip_from(self, tick: int) -> None:
        """Both feet grip from ``tick`` on (a fall)."""
        self.friction[tick:] = self.grip.friction
        self._rows = self.friction.tolist()


def _widened(mask: np.ndarray, ticks: int) -> np.ndarray:
    """``mask`` ``(T, F)`` true also within ``ticks`` ticks of where it is true."""
    out = mask.copy()
    for shift in range(1, ticks + 1):
        out[shift:] |= mask[:-shift]
        out[:-shift] |= mask[shift:]
    return out


class ContactLog:
    """The ground contacts of a run, at the control rate.

    Attributes:
        ground_contact: ``(T, B)`` whether each bone touched the ground on each tick.
        max_penetration_m: the deepest penetration of any contact with the ground.
        first_contact: bone -> the time it first touched the ground (the feet are not listed).
        head_impact_speed: the head's speed (m/s) when it first touched the ground, or None.
    """

    def __init__(self, character: Character, ticks: int) -> None:
        model = character.model
        self.ground_contact = np.zeros((ticks, model.nbody - 1), dtype=bool)
        self.max_penetration_m = 0.0
        self.first_contact: dict[str, float] = {}
        self.head_impact_speed: float | None = None
        self._ground = model.geom("ground").id
        self._geom_body = model.geom_bodyid.tolist()
        self._feet = tuple(character.body_id(name) for name in FEET)
        self._neck = character.body_id("neck")
        self._names = character.bones

    def record(self, model: mujoco.MjModel, data: mujoco.MjData, tick: int, t: float) -> None:
        """The tick's ground contacts (at time ``t``). A plain loop: a tick has a handful of
        contacts, fewer than NumPy's per-call cost."""
        ground = self._ground
        on_ground = self.ground_contact[tick]
        contact = data.contact
        for (a, b), dist in zip(contact.geom.tolist(), contact.dist.tolist()):
            if a != ground and b != ground:
                continue
            if -dist > self.max_penetration_m:
                self.max_penetration_m = -dist
            body = self._geom_body[b if a == ground else a]
            on_ground[body - 1] = True
            if body in self._feet:
                continue
            name = self._names[body - 1]
            if name not in self.first_contact:
                self.first_contact[name] = round(t, 6)
                if body == self._neck:
                    velocity = np.zeros(6)
                    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
                    self.head_impact_speed = float(np.linalg.norm(velocity[3:]))
