"""Phases 1 and 2 of the retarget: the world rotation each rig bone aims for, trunk then limbs.

For every rig bone the source gives a direction per frame (its segment) and a secondary direction
that fixes the twist: the hips' and shoulders' left-right line for the trunk and head, the limb's
bend-plane normal for the arms, legs, hands and feet. The rig bone's world rotation carries the
same two directions of the rig's rest pose (a T-pose) onto them, so rest-pose conventions (T, A,
arms along X, folded zero poses) do not matter. Where the source's own neutral pose is not the
rig's, the turn between them is taken out (:func:`~.geometry.neutral_turn`): the pelvis turns as
the source's hip joint does from the standing reference; the two spine bones as the source's
lower and upper spine do from the neutral pose, where both lie along its hips-to-neck line; a
hand as the source's does from where it lies along its forearm; a foot stands flat where the
source's stands flat.

The clip's constants (rest frames, neutral turns) are worked out with NumPy; the frames are aimed
one by one in compiled code (:func:`_aim_frames`).

Shapes: ``F`` frames, ``B`` rig bones; world rotations ``(F, B, 3, 3)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mocap.pipeline import kernels as k
from mocap.pipeline.memo import per_object
from mocap.pipeline.rig import Rig

from .geometry import axes_frame, bend_reference, bone_segments, neutral_turn, rig_segments, unit
from .inputs import RetargetInputs

__all__ = ["Aims", "aim_bones", "LIMBS", "TIPS"]

#: Each limb's upper and lower bone.
LIMBS = (
    ("left_upper_arm", "left_lower_arm"),
    ("right_upper_arm", "right_lower_arm"),
    ("left_upper_leg", "left_lower_leg"),
    ("right_upper_leg", "right_lower_leg"),
)
#: Each limb's tip and the bone it hangs from.
TIPS = {"left_lower_arm": "left_hand", "right_lower_arm": "right_hand", "left_lower_leg": "left_foot", "right_lower_leg": "right_foot"}
_TRUNK = ("hip", "hip_to_torso", "torso", "neck", "left_shoulder", "right_shoulder")
#: A limb bent less than this (its sine) says little about its bend plane.
_WEAK_BEND = math.sin(math.radians(12.0))


@dataclass(frozen=True)
class Aims:
    """The rig bones' aimed world rotations.

    Attributes:
        world: ``(F, B, 3, 3)`` each bone's world rotation.
        normals: ``(F, 4, 3)`` each limb's bend-plane normal, in :data:`LIMBS`' order.
        hip_rest_axes: ``(3, 3)`` the rig's hip axes at rest (up the spine, left across the hips).
        rest_frames: ``(B, 3, 3)`` each bone's rest direction and secondary at rest, as a frame.
        n_rest: ``(4, 3)`` each limb's bend-plane normal at rest.
    """

    world: np.ndarray
    normals: np.ndarray
    hip_rest_axes: np.ndarray
    rest_frames: np.ndarray
    n_rest: np.ndarray


def _neutral_points(inputs: RetargetInputs) -> np.ndarray:
    """The frames ``(N, P, 3)`` the neutral turns are measured over: the held reference pose when
    the take has one, else the whole take (a single standing frame of a dance or a dribble has the
    back arched or a wrist bent)."""
    return inputs.reference.points[None] if inputs.reference.held else inputs.pose.points


@dataclass(frozen=True)
class _RigFrames:
    """What the aims need of a rig, worked out once per rig: each bone's rest frame (its rest
    direction twisted by its secondary at rest; the feet's are the clip's), the limbs' bend
    normals at rest, the hip axes at rest, the parents, the rest directions and the trunk's,
    sides' and limbs' bone indices."""

    rest_frames: np.ndarray
    n_rest: np.ndarray
    hip_rest_axes: np.ndarray
    parents: np.ndarray
    rest_dirs: np.ndarray
    trunk: np.ndarray
    sides: np.ndarray
    limbs: np.ndarray


@per_object()
def _rig_frames(rig: Rig) -> _RigFrames:
    index = {b.name: i for i, b in enumerate(rig.bones)}
    rest = rig_segments(rig)
    bones = len(rig.bones)

    def direction(bone: str) -> np.ndarray:
        return rest[bone][1] - rest[bone][0]

    hips_rest = rest["left_upper_leg"][0] - rest["right_upper_leg"][0]
    arms_rest = rest["left_upper_arm"][0] - rest["right_upper_arm"][0]
    spine_rest = rest["neck"][0] - rest["hip"][0]
    secondary_rest = {"hip": hips_rest, "hip_to_torso": unit(hips_rest) + unit(arms_rest), "torso": arms_rest, "neck": arms_rest,
                      "left_shoulder": spine_rest, "right_shoulder": spine_rest}
    rest_frames = np.tile(np.eye(3), (bones, 1, 1))
    for bone, sec in secondary_rest.items():
        rest_frames[index[bone]] = axes_frame(direction(bone), sec)
    n_rest = np.zeros((4, 3))
    for n, (upper, lower) in enumerate(LIMBS):
        n_rest[n] = bend_reference(rig, rest, upper, lower)
        for bone in (upper, lower, TIPS[lower]):
            rest_frames[index[bone]] = axes_frame(direction(bone), n_rest[n])
    return _RigFrames(
        rest_frames=rest_frames,
        n_rest=n_rest,
        hip_rest_axes=axes_frame(direction("hip"), hips_rest),
        parents=np.array([-1 if b.parent is None else index[b.parent] for b in rig.bones], dtype=np.int64),
        rest_dirs=np.array([direction(b.name) if b.name in rest else np.zeros(3) for b in rig.bones]),
        trunk=np.array([index[b] for b in _TRUNK], dtype=np.int64),
        sides=np.array([index[b] for b in ("left_upper_leg", "right_upper_leg", "left_upper_arm", "right_upper_arm")], dtype=np.int64),
        limbs=np.array([[index[u], index[l], index[TIPS[l]]] for u, l in LIMBS], dtype=np.int64),
    )


def aim_bones(inputs: RetargetInputs) -> Aims:
    """Every rig bone's aimed world rotation (see the module docstring)."""
    index, rig = inputs.index, inputs.rig
    bones = len(index)
    mapping = inputs.mapping
    frames = _rig_frames(rig)
    hip_rest_axes = frames.hip_rest_axes
    rest_frames = frames.rest_frames.copy()
    for n, side in ((2, "left"), (3, "right")):
        if side in inputs.reference.feet:
            # A foot matches the source's flat foot line, not the rig's: the rig's runs to the sole
            # under the toes, a source's to its toe joint or tip (higher), and matching those would
            # stand the rig on its heels. Both stand flat there, so this keeps the soles flat.
            rest_frames[frames.limbs[n, 2]] = axes_frame(hip_rest_axes @ inputs.reference.feet[side], frames.n_rest[n])
    base = _neutral_points(inputs)
    if inputs.reference.held:
        at = bone_segments(mapping, base, spine_ratio=inputs.spine_ratio)
        starts, ends = np.zeros((len(base), bones, 3)), np.zeros((len(base), bones, 3))
        for bone, (s, e) in at.items():
            starts[:, index[bone]], ends[:, index[bone]] = s, e
    else:
        at, starts, ends = inputs.source, inputs.starts, inputs.ends
    present = np.array([b.name in at for b in rig.bones])
    chord = np.ascontiguousarray(base[:, mapping.start("neck")] - base[:, mapping.start("hip")])
    turns = np.empty((bones, 3, 3))
    _neutral_turns(starts, ends, present, chord, frames.trunk, frames.sides, frames.limbs, turns)
    # The pelvis turns as the source's hips joint does from the standing reference (the hips-to-
    # chest line would add the lumbar spine's bend to it), from the reference's hip axes.
    pelvis = inputs.reference.pelvis @ hip_rest_axes.T
    points = inputs.pose.points
    spine_up = np.ascontiguousarray(points[:, mapping.start("neck")] - points[:, mapping.start("hip")])
    hip_rotation = np.ascontiguousarray(inputs.pose.rotations[:, mapping.start("hip")])
    world = np.empty((inputs.frames, bones, 3, 3))
    normals = np.empty((inputs.frames, 4, 3))
    _aim_frames(inputs.starts, inputs.ends, inputs.has_direction, frames.parents, frames.trunk, frames.sides, frames.limbs, spine_up, hip_rotation,
                pelvis, rest_frames, turns, frames.rest_dirs, frames.n_rest, world, normals)
    return Aims(world=world, normals=normals, hip_rest_axes=hip_rest_axes, rest_frames=rest_frames, n_rest=frames.n_rest)


@njit(cache=True, nogil=True)
def _neutral_turns(starts, ends, present, chord, trunk, sides, limbs, turns):  # type: ignore[no-untyped-def]
    """Each bone's turn ``(B, 3, 3)`` from the neutral frames (identity but for the spine bones
    and the hands), from the source segments ``(N, B, 3)`` there (``present``: the bones mapped)
    and the hips-to-neck line ``chord`` ``(N, 3)``.

    The two spine bones turn as the source's lower and upper spine do from the neutral pose,
    where both lie along its hips-to-neck line: a spine that is curved when standing (Character
    Creator's, 24 degrees between its lumbar and thoracic parts) stands the rig's up straight there
    instead of bending its chest past the limits on every frame. A hand turns as the source's does
    from the neutral pose, where it lies along its forearm: a source whose palm line sits 25
    degrees off its forearm's on the mean (Character Creator's) bends the rig's wrist by what it
    bends from there. (The arms' segments are the same with the spine split or not.)"""
    frames = starts.shape[0]
    for b in range(turns.shape[0]):
        for r in range(3):
            for c in range(3):
                turns[b, r, c] = 1.0 if r == c else 0.0
    d = np.empty((frames, 3))
    w = np.empty((frames, 3))
    s = np.empty((frames, 3))
    for n in (1, 2):  # hip_to_torso, torso
        b = trunk[n]
        if not present[b]:
            continue
        for f in range(frames):
            legs = k.unit(k.sub(_vec(starts, f, sides[0]), _vec(starts, f, sides[1])))
            arms = k.unit(k.sub(_vec(starts, f, sides[2]), _vec(starts, f, sides[3])))
            sec = k.add(legs, arms) if n == 1 else arms
            for c in range(3):
                d[f, c] = ends[f, b, c] - starts[f, b, c]
                w[f, c] = chord[f, c]
                s[f, c] = sec[c]
        _set_turn(turns, b, neutral_turn(d, w, s))
    for n in range(2):  # the arms
        upper, lower, tip = limbs[n, 0], limbs[n, 1], limbs[n, 2]
        if not (present[upper] and present[lower] and present[tip]):
            continue
        for f in range(frames):
            along = k.sub(_vec(ends, f, lower), _vec(starts, f, lower))
            arm = k.sub(_vec(ends, f, upper), _vec(starts, f, upper))
            plane = k.cross(arm, along)
            if k.norm(plane) < 0.2 * k.norm(along) * k.norm(arm):
                plane = k.cross(along, (chord[f, 0], chord[f, 1], chord[f, 2]))
            for c in range(3):
                d[f, c] = ends[f, tip, c] - starts[f, tip, c]
                w[f, c] = along[c]
                s[f, c] = plane[c]
        _set_turn(turns, tip, neutral_turn(d, w, s))


@njit(cache=True, nogil=True)
def _set_turn(turns, b, m):  # type: ignore[no-untyped-def]
    for r in range(3):
        for c in range(3):
            turns[b, r, c] = m[r, c]


@njit(cache=True, nogil=True)
def _get_m(a, f, b):  # type: ignore[no-untyped-def]
    """The matrix ``a[f, b]`` (``(3, 3)``, rows by columns) as its columns."""
    return ((a[f, b, 0, 0], a[f, b, 1, 0], a[f, b, 2, 0]), (a[f, b, 0, 1], a[f, b, 1, 1], a[f, b, 2, 1]), (a[f, b, 0, 2], a[f, b, 1, 2], a[f, b, 2, 2]))


@njit(cache=True, nogil=True)
def _const_m(a, b):  # type: ignore[no-untyped-def]
    return ((a[b, 0, 0], a[b, 1, 0], a[b, 2, 0]), (a[b, 0, 1], a[b, 1, 1], a[b, 2, 1]), (a[b, 0, 2], a[b, 1, 2], a[b, 2, 2]))


@njit(cache=True, nogil=True)
def _set_m(a, f, b, m):  # type: ignore[no-untyped-def]
    for c in range(3):
        for r in range(3):
            a[f, b, r, c] = m[c][r]


@njit(cache=True, nogil=True)
def _vec(a, f, b):  # type: ignore[no-untyped-def]
    return (a[f, b, 0], a[f, b, 1], a[f, b, 2])


@njit(cache=True, nogil=True)
def _swing(start, end, v):  # type: ignore[no-untyped-def]
    """``v`` turned by the shortest rotation from direction ``start`` to ``end``, as geometry.swing."""
    a, b = k.unit(start), k.unit(end)
    axis = k.cross(a, b)
    sin = k.norm(axis)
    cos = k.dot(a, b)
    kk = k.scale(axis, 1.0 / max(sin, 1e-12))
    if sin < 1e-9 and cos < 0.0:
        spare = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
        kk = k.unit(k.cross(a, spare))
    return k.add(k.add(k.scale(v, cos), k.scale(k.cross(kk, v), sin)), k.scale(kk, k.dot(kk, v) * (1.0 - cos)))


@njit(cache=True, nogil=True)
def _place(world, f, b, parent, has_dir, start, end, secondary, rest_frames, turns, use_turn):  # type: ignore[no-untyped-def]
    """Aim bone ``b`` on frame ``f`` along its source direction, twisted by ``secondary``; rigid
    with its parent when it has no direction."""
    if not has_dir[b]:
        if parent >= 0:
            for r in range(3):
                for c in range(3):
                    world[f, b, r, c] = world[f, parent, r, c]
        else:
            _set_m(world, f, b, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
        return
    frame = k.axes_frame(k.sub(_vec(end, f, b), _vec(start, f, b)), secondary)
    if use_turn:
        frame = k.mm(frame, _const_m(turns, b))
    _set_m(world, f, b, k.mmt(frame, _const_m(rest_frames, b)))


@njit(cache=True, nogil=True)
def _aim_frames(start, end, has_dir, parents, trunk, sides, limbs, spine_up, hip_rotation, pelvis, rest_frames, turns, rest_dirs, n_rest, world, normals):  # type: ignore[no-untyped-def]
    """Aim every bone on every frame into ``world`` ``(F, B, 3, 3)`` and the limbs' bend normals
    into ``normals`` ``(F, 4, 3)``. ``trunk``: hip, hip_to_torso, torso, neck, shoulders;
    ``sides``: the left and right thighs and upper arms; ``limbs`` ``(4, 3)``: upper, lower, tip."""
    frames = start.shape[0]
    pelvis_m = ((pelvis[0, 0], pelvis[1, 0], pelvis[2, 0]), (pelvis[0, 1], pelvis[1, 1], pelvis[2, 1]), (pelvis[0, 2], pelvis[1, 2], pelvis[2, 2]))
    for f in range(frames):
        hips_left = k.sub(_vec(start, f, sides[0]), _vec(start, f, sides[1]))
        arms_left = k.sub(_vec(start, f, sides[2]), _vec(start, f, sides[3]))
        trunk_left = k.add(k.unit(hips_left), k.unit(arms_left))
        up = (spine_up[f, 0], spine_up[f, 1], spine_up[f, 2])
        secondary = (hips_left, trunk_left, arms_left, arms_left, up, up)
        for n in range(6):
            b = trunk[n]
            _place(world, f, b, parents[b], has_dir, start, end, secondary[n], rest_frames, turns, False)
        for n in (1, 2):  # the spine bones, from the neutral pose
            b = trunk[n]
            _place(world, f, b, parents[b], has_dir, start, end, secondary[n], rest_frames, turns, True)
        q = (hip_rotation[f, 0], hip_rotation[f, 1], hip_rotation[f, 2], hip_rotation[f, 3])
        _set_m(world, f, trunk[0], k.mm(k.q_to_m(q), pelvis_m))
        for n in range(4):
            upper, lower, tip = limbs[n, 0], limbs[n, 1], limbs[n, 2]
            parent = _get_m(world, f, parents[upper])
            nr = (n_rest[n, 0], n_rest[n, 1], n_rest[n, 2])
            guess = k.mv(parent, nr)
            if has_dir[upper]:
                # A nearly straight source limb says little about its bend plane: it keeps the one the
                # rig's limb would have if its upper bone swung straight from the rest pose.
                u = k.sub(_vec(end, f, upper), _vec(start, f, upper))
                uu = k.unit(u)
                guess = _swing(k.mv(parent, (rest_dirs[upper, 0], rest_dirs[upper, 1], rest_dirs[upper, 2])), u, guess)
                guess = k.sub(guess, k.scale(uu, k.dot(guess, uu)))
                if has_dir[lower]:
                    bend = k.cross(uu, k.unit(k.sub(_vec(end, f, lower), _vec(start, f, lower))))
                    w = min(1.0, max(0.0, k.norm(bend) / _WEAK_BEND))
                    guess = k.add(k.scale(k.unit(bend), w), k.scale(k.unit(guess), 1.0 - w))
            normal = k.unit(guess)
            for c in range(3):
                normals[f, n, c] = normal[c]
            _place(world, f, upper, parents[upper], has_dir, start, end, normal, rest_frames, turns, False)
            _place(world, f, lower, parents[lower], has_dir, start, end, normal, rest_frames, turns, False)
            _place(world, f, tip, parents[tip], has_dir, start, end, normal, rest_frames, turns, True)
