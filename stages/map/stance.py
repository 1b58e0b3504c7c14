"""Contacts of a rig motion put on the user's character (:mod:`.onto`): planted feet kept planted
at the character's proportions.

A foot is planted where the rig's is (the one definition, :func:`mocap.pipeline.contact.planted`,
on the rig's ankles). A planted ankle is held where it stands on average over the plant (gaps of
less than :data:`EASE_S` closed), eased in and out over :data:`EASE_S`, at its standing height
plus what the rig's ankle rises above its own (scaled: a heel coming up lifts it). On every frame
the foot's lowest point (its skin's hull, else its joints) stays on or above the floor. The hips
drop where a leg could not reach its ankle; each leg is then solved by two-bone IK in its own
knee plane, the thigh and its helpers turned by one rotation, the shin and its helpers by
another, the foot keeping its world rotation.

Shapes: ``F`` frames, ``J`` joints of the character; rotations (w, x, y, z).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
from numba import njit

from mocap.pipeline import kernels as k
from mocap.pipeline import rotations as rot
from mocap.pipeline.contact import planted
from mocap.pipeline.motion import Motion

from .character import SIDES, Character

__all__ = ["EASE_S", "place_feet", "place_hands", "solve_limb"]

#: Seconds over which a planted ankle's hold eases in before the plant and out after it.
EASE_S = 0.1
#: A leg reaches at most this share of its length (a straight knee has no plane to bend in).
_REACH = 0.995


def place_feet(character: Character, rig_motion: Motion, rig_pos: np.ndarray, size: float, hips: np.ndarray, world: np.ndarray, positions: np.ndarray,
               positions_of: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The hips ``(F, 3)`` lowered where a planted foot could not reach, and the world rotations
    ``(F, J, 4)`` with the legs solved. ``rig_pos`` ``(F, B, 3)``: the rig's joints; ``size``: the
    rig motion's size over the rig's; ``positions`` ``(F, J, 3)``: the character's joints as posed;
    ``positions_of(hips, world)``: them again for other hips."""
    dt = float(rig_motion.frame_time_s)
    ease = max(1, round(EASE_S / dt))
    rig_names = rig_motion.skeleton.names
    bind_pos = character.bind_pos
    goals, lengths = {}, {}
    drop = np.zeros(len(hips))
    for side in SIDES:
        hip, knee, ankle = character.leg(side)
        lengths[side] = (float(np.linalg.norm(bind_pos[knee] - bind_pos[hip])), float(np.linalg.norm(bind_pos[ankle] - bind_pos[knee])))
        rig_ankle = rig_pos[:, rig_names.index(f"{side}_foot")]
        rise = (rig_ankle[:, 1] - character.rig_ankles[side][1] * size) / (character.scale * size)
        goal = _ankle_goal(positions[:, ankle], planted(rig_ankle, dt), float(bind_pos[ankle, 1]), rise, ease)
        up = rot.to_matrix(world[:, ankle])[:, 1]  # (F, 3): a point's height above the ankle is this row times it
        sole = (up @ character.soles[side].T).min(axis=1)  # (F,) the foot's lowest point
        goal[:, 1] = np.maximum(goal[:, 1], -sole)
        goals[side] = goal
        drop = np.maximum(drop, _drop_to_reach(positions[:, hip], goal, _REACH * sum(lengths[side])))
    if drop.any():
        hips = hips - np.outer(_smooth_max(drop, ease), [0.0, 1.0, 0.0])
        positions = positions_of(hips, world)
    for side in SIDES:
        world = solve_limb(world, positions, character, f"{side}_leg", goals[side], lengths[side])
    return hips, world


def place_hands(character: Character, rig_motion: Motion, rig_pos: np.ndarray, world: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """The world rotations ``(F, J, 4)`` with both arms solved so that each wrist is where the
    rig's is from the middle of the rig's shoulders, scaled by the ratio of arm lengths (hands that
    meet on the rig meet on the character). Left as they are without both arms mapped to hands."""
    if not all(f"{side}_arm" in character.limbs for side in SIDES):
        return world
    rig_names = rig_motion.skeleton.names
    rig_arm = [rig_names.index(f"{side}_{b}") for side in SIDES for b in ("upper_arm", "lower_arm", "hand")]
    arms = [character.limb(f"{side}_arm") for side in SIDES]
    bind_pos = character.bind_pos
    lengths = [(float(np.linalg.norm(bind_pos[m] - bind_pos[t])), float(np.linalg.norm(bind_pos[e] - bind_pos[m]))) for t, m, e in arms]
    rig_length = np.mean([np.linalg.norm(rig_pos[:, rig_arm[3 * s + 1]] - rig_pos[:, rig_arm[3 * s]], axis=1)
                          + np.linalg.norm(rig_pos[:, rig_arm[3 * s + 2]] - rig_pos[:, rig_arm[3 * s + 1]], axis=1) for s in range(2)], axis=0)
    ratio = (sum(lengths[0]) + sum(lengths[1])) / 2.0 / rig_length  # (F,) the character's arms over the rig's
    rig_middle = (rig_pos[:, rig_arm[0]] + rig_pos[:, rig_arm[3]]) / 2.0
    middle = (positions[:, arms[0][0]] + positions[:, arms[1][0]]) / 2.0
    for s, side in enumerate(SIDES):
        goal = middle + (rig_pos[:, rig_arm[3 * s + 2]] - rig_middle) * ratio[:, None]
        world = solve_limb(world, positions, character, f"{side}_arm", goal, lengths[s])
    return world


def _ankle_goal(ankle: np.ndarray, down: np.ndarray, height: float, rise: np.ndarray, ease: int) -> np.ndarray:
    """Where an ankle ``(F, 3)`` goes: held over each plant (gaps shorter than ``ease`` frames
    closed), at ``height`` plus the rig ankle's ``rise`` ``(F,)`` over its standing height while
    held."""
    down = down.copy()
    runs = _runs(down)
    for (_, end), (start, _) in itertools.pairwise(runs):
        if start - end < ease:
            down[end:start] = True
    goal = ankle.copy()
    weight = np.zeros(len(ankle))
    held = np.zeros_like(ankle)
    for start, end in _runs(down):
        spot = ankle[start:end].mean(axis=0)
        lo, hi = max(0, start - ease), min(len(ankle), end + ease)
        ramp = np.ones(hi - lo)
        before, after = start - lo, hi - end
        ramp[:before] = (np.arange(before) + 1) / (before + 1)
        if after:
            ramp[-after:] = (np.arange(after)[::-1] + 1) / (after + 1)
        take = ramp > weight[lo:hi]
        held[lo:hi][take] = spot
        held[lo:hi, 1] = np.where(take, height + np.maximum(rise[lo:hi], 0.0), held[lo:hi, 1])
        weight[lo:hi] = np.maximum(weight[lo:hi], ramp)
    return goal + (held - goal) * weight[:, None]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, end)]`` of the runs of True in ``mask`` ``(F,)``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _drop_to_reach(hip: np.ndarray, goal: np.ndarray, reach: float) -> np.ndarray:
    """How far ``(F,)`` the hip joints ``(F, 3)`` go down so that ``goal`` ``(F, 3)`` is within ``reach``."""
    flat = goal - hip
    flat[:, 1] = 0.0
    horizontal = np.minimum(np.linalg.norm(flat, axis=1), reach)
    below = hip[:, 1] - goal[:, 1]  # the vertical the leg may span
    return np.maximum(0.0, below - np.sqrt(reach * reach - horizontal * horizontal))


def _smooth_max(values: np.ndarray, width: int) -> np.ndarray:
    """The largest value within ``width`` frames, eased: a drop comes in and goes out gradually."""
    padded = np.pad(values, width, mode="edge")
    peak = np.lib.stride_tricks.sliding_window_view(padded, 2 * width + 1).max(axis=1)
    kernel = np.hanning(2 * width + 3)[1:-1]
    return np.maximum(np.convolve(np.pad(peak, width, mode="edge"), kernel / kernel.sum(), mode="valid"), values)


def solve_limb(world: np.ndarray, positions: np.ndarray, character: Character, limb: str, goal: np.ndarray, lengths: tuple[float, float]) -> np.ndarray:
    """``world`` with one limb (``"left_leg"``, ..., ``"right_arm"``) turned so its end joint reaches
    ``goal`` ``(F, 3)``: its upper bone's joints by one rotation, its lower bone's by another, the
    foot or hand keeping its own; it bends in its current plane, or where it is straight, about
    its bend normal (:attr:`Character.bends`). ``positions`` ``(F, J, 3)``: the joints as posed."""
    out = world.copy()
    upper, lower = character.limbs[limb]
    bend = rot.rotate(world[:, character.pelvis], character.bends[limb][None])
    _limb_kernel(out, positions, *character.limb(limb), np.asarray(upper, dtype=np.int64), np.asarray(lower, dtype=np.int64), np.ascontiguousarray(goal),
                 *lengths, np.ascontiguousarray(bend))
    return out


@njit(cache=True, nogil=True)
def _limb_kernel(world, positions, hip, knee, ankle, thigh_joints, shin_joints, goal, l1, l2, lateral):  # type: ignore[no-untyped-def]
    """Two-bone IK per frame (see :func:`solve_limb`), in place in ``world``."""
    for f in range(world.shape[0]):
        top = (positions[f, hip, 0], positions[f, hip, 1], positions[f, hip, 2])
        mid = (positions[f, knee, 0], positions[f, knee, 1], positions[f, knee, 2])
        end = (positions[f, ankle, 0], positions[f, ankle, 1], positions[f, ankle, 2])
        thigh, shin = k.unit(k.sub(mid, top)), k.unit(k.sub(end, mid))
        normal = k.unit(k.add(k.cross(thigh, shin), k.scale((lateral[f, 0], lateral[f, 1], lateral[f, 2]), 0.05)))
        reach = k.sub((goal[f, 0], goal[f, 1], goal[f, 2]), top)
        distance = min(max(k.norm(reach), abs(l1 - l2) + 1e-4), (l1 + l2) * (1.0 - 1e-4))
        h = k.unit(reach)
        n = k.unit(k.sub(normal, k.scale(h, k.dot(normal, h))))
        angle = np.arccos(min(1.0, max(-1.0, (l1 * l1 + distance * distance - l2 * l2) / (2.0 * l1 * distance))))
        new_thigh = k.sub(k.scale(h, np.cos(angle)), k.scale(k.cross(n, h), np.sin(angle)))
        new_shin = k.unit(k.sub(k.scale(h, distance), k.scale(new_thigh, l1)))
        first = _between(thigh, new_thigh)
        second = k.qmul(_between(k.qrot(first, shin), new_shin), first)
        for joints, q in ((thigh_joints, first), (shin_joints, second)):
            for j in joints:
                r = k.qnormalize(k.qmul(q, (world[f, j, 0], world[f, j, 1], world[f, j, 2], world[f, j, 3])))
                for i in range(4):
                    world[f, j, i] = r[i]


@njit(cache=True, nogil=True)
def _between(a, b):  # type: ignore[no-untyped-def]
    """The shortest rotation taking unit vector ``a`` to ``b``."""
    w = 1.0 + k.dot(a, b)
    if w < 1e-9:  # half a turn: about any axis normal to a
        axis = k.cross(a, (1.0, 0.0, 0.0))
        if k.norm(axis) < 1e-6:
            axis = k.cross(a, (0.0, 1.0, 0.0))
        axis = k.unit(axis)
        return (0.0, axis[0], axis[1], axis[2])
    c = k.cross(a, b)
    return k.qnormalize((w, c[0], c[1], c[2]))
