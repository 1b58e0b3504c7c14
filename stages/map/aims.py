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

Shapes: ``F`` frames, ``B`` rig bones; world rotations ``(F, B, 3, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.pipeline import rotations as rot

from .geometry import axes_frame, bend_reference, bone_segments, neutral_turn, swing, unit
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
_WEAK_BEND = np.sin(np.radians(12.0))


@dataclass(frozen=True)
class Aims:
    """The rig bones' aimed world rotations.

    Attributes:
        world: ``(F, B, 3, 3)`` each bone's world rotation.
        normals: limb's upper bone -> ``(F, 3)`` the limb's bend-plane normal.
        hip_rest_axes: ``(3, 3)`` the rig's hip axes at rest (up the spine, left across the hips).
    """

    world: np.ndarray
    normals: dict[str, np.ndarray]
    hip_rest_axes: np.ndarray


def aim_bones(inputs: RetargetInputs) -> Aims:
    """Every rig bone's aimed world rotation (see the module docstring)."""
    world = np.empty((inputs.frames, len(inputs.index), 3, 3))
    hip_rest_axes = _aim_trunk(inputs, world)
    normals = _aim_limbs(inputs, world, hip_rest_axes)
    return Aims(world=world, normals=normals, hip_rest_axes=hip_rest_axes)


def _place(inputs: RetargetInputs, world: np.ndarray, bone: str, sec_src: np.ndarray, sec_rest: np.ndarray, *,
           rest_vector: np.ndarray | None = None, turn: np.ndarray | None = None) -> None:
    """Aim ``bone`` along its source direction, twisted by ``sec_src`` as the rest pose is by
    ``sec_rest``; ``turn`` ``(3, 3)``: taken out in the bone's frame (a neutral pose's)."""
    i = inputs.index[bone]
    parent = inputs.rig.bones[i].parent
    d = inputs.direction(bone)
    if d is None:  # nothing to follow: rigid with the parent
        world[:, i] = world[:, inputs.index[parent]] if parent else np.eye(3)
        return
    rest_frame = axes_frame(inputs.rest_direction(bone) if rest_vector is None else rest_vector, sec_rest)
    frame = axes_frame(d, sec_src)
    world[:, i] = (frame if turn is None else frame @ turn) @ rest_frame.T


def _neutral_points(inputs: RetargetInputs) -> np.ndarray:
    """The frames ``(N, P, 3)`` the neutral turns are measured over: the held reference pose when
    the take has one, else the whole take (a single standing frame of a dance or a dribble has the
    back arched or a wrist bent)."""
    return inputs.reference.points[None] if inputs.reference.held else inputs.pose.points


def _aim_trunk(inputs: RetargetInputs, world: np.ndarray) -> np.ndarray:
    """Phase 1: the pelvis, spine, neck and clavicles. Returns the rig's hip axes at rest."""
    src, rest, mapping = inputs.source, inputs.rest, inputs.mapping
    points = inputs.pose.points

    def side_line(a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
        return src[a][0] - src[b][0], rest[a][0] - rest[b][0]

    hips_left = side_line("left_upper_leg", "right_upper_leg")
    arms_left = side_line("left_upper_arm", "right_upper_arm")
    trunk_left = (unit(hips_left[0]) + unit(arms_left[0]), unit(hips_left[1]) + unit(arms_left[1]))
    hip_at, neck_at = mapping.start("hip"), mapping.start("neck")
    spine_up = (points[:, neck_at] - points[:, hip_at], rest["neck"][0] - rest["hip"][0])
    secondary = {"hip": hips_left, "hip_to_torso": trunk_left, "torso": arms_left, "neck": arms_left,
                 "left_shoulder": spine_up, "right_shoulder": spine_up}
    for bone in _TRUNK:
        _place(inputs, world, bone, *secondary[bone])
    # The two spine bones turn as the source's lower and upper spine do from the neutral pose,
    # where both lie along its hips-to-neck line: a spine that is curved when standing (Character
    # Creator's, 24 degrees between its lumbar and thoracic parts) stands the rig's up straight
    # there instead of bending its chest past the limits on every frame.
    base = _neutral_points(inputs)
    at = bone_segments(mapping, base, spine_ratio=inputs.spine_ratio)
    at_left = {bone: unit(at[f"left_{part}"][0] - at[f"right_{part}"][0]) for bone, part in (("hips", "upper_leg"), ("arms", "upper_arm"))}
    at_secondary = {"hip_to_torso": at_left["hips"] + at_left["arms"], "torso": at_left["arms"]}
    chord = base[:, neck_at] - base[:, hip_at]
    for bone in ("hip_to_torso", "torso"):
        turn = neutral_turn(at[bone][1] - at[bone][0], chord, at_secondary[bone]) if bone in at else None
        _place(inputs, world, bone, *secondary[bone], turn=turn)
    # The pelvis turns as the source's hips joint does from the standing reference (the hips-to-
    # chest line would add the lumbar spine's bend to it), from the reference's hip axes.
    rig_axes = axes_frame(inputs.rest_direction("hip"), hips_left[1])
    hip_joint = mapping.start("hip")
    world[:, inputs.index["hip"]] = rot.to_matrix(inputs.pose.rotations[:, hip_joint]) @ inputs.reference.pelvis @ rig_axes.T
    return rig_axes


def _aim_limbs(inputs: RetargetInputs, world: np.ndarray, hip_rest_axes: np.ndarray) -> dict[str, np.ndarray]:
    """Phase 2: arms, legs, hands and feet, in their bend planes. Returns the bend-plane normals."""
    rig, index = inputs.rig, inputs.index
    base = _neutral_points(inputs)
    at = bone_segments(inputs.mapping, base)
    chord = base[:, inputs.mapping.start("neck")] - base[:, inputs.mapping.start("hip")]
    normals: dict[str, np.ndarray] = {}
    for upper, lower in LIMBS:
        n_rest = bend_reference(rig, inputs.rest, upper, lower)
        parent = world[:, index[rig.bone(upper).parent or "hip"]]
        u, l = inputs.direction(upper), inputs.direction(lower)
        guess = parent @ n_rest
        if u is not None:
            # A nearly straight source limb says little about its bend plane: it keeps the one the
            # rig's limb would have if its upper bone swung straight from the rest pose.
            guess = swing(parent @ inputs.rest_direction(upper), u, guess)
            guess = guess - np.sum(guess * unit(u), axis=-1, keepdims=True) * unit(u)
            if l is not None:
                bend = np.cross(unit(u), unit(l))
                w = np.clip(np.linalg.norm(bend, axis=-1, keepdims=True) / _WEAK_BEND, 0.0, 1.0)
                guess = w * unit(bend) + (1.0 - w) * unit(guess)
        normals[upper] = unit(guess)
        _place(inputs, world, upper, normals[upper], n_rest)
        _place(inputs, world, lower, normals[upper], n_rest)
        tip = TIPS[lower]
        side = tip.split("_")[0]
        foot_rest = None
        if tip.endswith("foot") and side in inputs.reference.feet:
            # A foot matches the source's flat foot line, not the rig's: the rig's runs to the sole
            # under the toes, a source's to its toe joint or tip (higher), and matching those would
            # stand the rig on its heels. Both stand flat there, so this keeps the soles flat.
            foot_rest = hip_rest_axes @ inputs.reference.feet[side]
        hand_turn = None
        if tip.endswith("hand") and all(b in at for b in (tip, lower, upper)):
            # A hand turns as the source's does from the neutral pose, where it lies along its
            # forearm: a source whose palm line sits 25 degrees off its forearm's on the mean
            # (Character Creator's) bends the rig's wrist by what it bends from there.
            along, hand, arm = (at[b][1] - at[b][0] for b in (lower, tip, upper))
            plane = np.cross(arm, along)
            weak = np.linalg.norm(plane, axis=-1) < 0.2 * np.linalg.norm(along, axis=-1) * np.linalg.norm(arm, axis=-1)
            plane = np.where(weak[:, None], np.cross(along, chord), plane)
            hand_turn = neutral_turn(hand, along, plane)
        _place(inputs, world, tip, normals[upper], n_rest, rest_vector=foot_rest, turn=hand_turn)
    return normals
