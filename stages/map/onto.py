"""A rig motion (the physics result, or the mapped motion) on the user's character (:mod:`.character`).

1. **Directions.** Mapping the character's bind pose gave each rig bone a world rotation ``M_b``;
   the motion gives ``R_b(t)``. Each joint of the character mapped to ``b`` turns in the world by
   what the rig bone turned from there, ``W_j(t) = R_b(t) M_b^-1 W_bind_j``, so its bone points
   where the rig's points, whatever the character's rest pose (T, A) or joint frames. Joints the
   rig does not drive (fingers, toes, face, helpers, a root bone) keep their bind pose relative to
   their parent.
2. **Root.** The hips move as the rig's root moves from where the mapped bind pose put it, scaled
   by the ratio of leg lengths, on the character's floor.
3. **Contacts** (:mod:`.stance`): planted feet held, at the character's proportions, legs solved
   by two-bone IK, feet above the floor; optionally (``hands = "positions"``) the wrists where the
   rig's are from the middle of its shoulders, scaled by arm length, so that hands that meet (a
   clap, a two-handed grip) still do.
4. **Root motion.** ``"keep"``: the hips carry the travel (a root bone above them stays at rest).
   ``"in_place"``: the horizontal travel is taken off the hips and, where the character has a
   root bone above them, written on that bone instead.

The joints are posed frame by frame in compiled code (:func:`_pose_kernel`); the rest works on
whole clips with NumPy.

Shapes: ``F`` frames, ``J`` joints of the character, ``B`` rig bones; rotations (w, x, y, z).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit

from mocap.pipeline import kernels as k
from mocap.pipeline import rotations as rot
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.motion import Motion

from .character import Character
from .stance import place_feet, place_hands

__all__ = ["Hands", "RootMotion", "onto_character"]

RootMotion = Literal["keep", "in_place"]
Hands = Literal["directions", "positions"]


def onto_character(rig_motion: Motion, character: Character, *, root_motion: RootMotion = "keep", hands: Hands = "directions") -> Motion:
    """``rig_motion`` ``(F frames)`` on the character (see the module docstring). ``hands``:
    "directions" (the arms' bones point as the rig's) or "positions" (the wrists where the rig's
    are from the middle of its shoulders, scaled by arm length: hands that meet stay met)."""
    rig_pos, rig_world = forward_kinematics(rig_motion)
    # A rig scaled to its source (stages.map.scale = "source") moves in its own size.
    size = float(np.linalg.norm(np.asarray(rig_motion.skeleton.offsets_m)[1:]) / np.linalg.norm(np.asarray(character.rig.skeleton().offsets_m)[1:]))
    hips = character.bind_pos[character.pelvis] + (rig_pos[:, 0] - character.rig_root * size) / (character.scale * size)
    world, positions = pose(character, rig_world, hips)
    hips, world = place_feet(character, rig_motion, rig_pos, size, hips, world, positions, lambda h, w: pose(character, None, h, w)[1])
    if hands == "positions":
        world = place_hands(character, rig_motion, rig_pos, world, pose(character, None, hips, world)[1])
    return _assemble(rig_motion, character, world, hips, root_motion)


def pose(character: Character, rig_world: np.ndarray | None, hips: np.ndarray, world: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World rotations ``(F, J, 4)`` (from the rig bones' world rotations ``rig_world`` ``(F, B, 4)``,
    or as given in ``world``) and positions ``(F, J, 3)`` of the character's joints, its hips at
    ``hips`` ``(F, 3)``."""
    skeleton = character.bind.skeleton
    frames = len(hips)
    fixed = np.zeros(skeleton.num_joints, dtype=np.bool_)
    joint = character.pelvis
    while skeleton.parents[joint] >= 0:  # the pelvis' ancestors (a root bone) stay where they stand
        joint = skeleton.parents[joint]
        fixed[joint] = True
    out_world = np.empty((frames, skeleton.num_joints, 4)) if world is None else world
    positions = np.empty((frames, skeleton.num_joints, 3))
    _pose_kernel(np.asarray(skeleton.parents, dtype=np.int64), character.owner, np.zeros((frames, 1, 4)) if rig_world is None else rig_world,
                 character.rig_world, character.bind_world, character.bind.local_rotations_quat_wxyz[0], character.bind.joint_translations_m()[0], fixed, character.bind_pos,
                 character.pelvis, np.ascontiguousarray(hips), rig_world is not None, out_world, positions)
    return out_world, positions


@njit(cache=True, nogil=True)
def _pose_kernel(parents, owner, rig_world, rig_bind, bind_world, bind_local, offsets, fixed, bind_pos, pelvis, hips, turn, world, positions):  # type: ignore[no-untyped-def]
    """Per frame, parents first: a driven joint's world rotation is its rig bone's turn from the
    mapped bind pose (``R_b M_b^-1``) times its bind rotation, another's its parent's times its
    bind local rotation (only when ``turn``; else ``world`` is kept); its position its parent's
    plus its offset turned by its parent."""
    for f in range(world.shape[0]):
        for j in range(world.shape[1]):
            p = parents[j]
            if turn:
                if owner[j] >= 0:
                    c = owner[j]
                    turned = k.qmul((rig_world[f, c, 0], rig_world[f, c, 1], rig_world[f, c, 2], rig_world[f, c, 3]),
                                    k.qconj((rig_bind[c, 0], rig_bind[c, 1], rig_bind[c, 2], rig_bind[c, 3])))
                    q = k.qnormalize(k.qmul(turned, (bind_world[j, 0], bind_world[j, 1], bind_world[j, 2], bind_world[j, 3])))
                elif p < 0:
                    q = (bind_local[j, 0], bind_local[j, 1], bind_local[j, 2], bind_local[j, 3])
                else:
                    q = k.qmul((world[f, p, 0], world[f, p, 1], world[f, p, 2], world[f, p, 3]), (bind_local[j, 0], bind_local[j, 1], bind_local[j, 2], bind_local[j, 3]))
                for i in range(4):
                    world[f, j, i] = q[i]
            if j == pelvis:
                t = (hips[f, 0], hips[f, 1], hips[f, 2])
            elif fixed[j] or p < 0:
                t = (bind_pos[j, 0], bind_pos[j, 1], bind_pos[j, 2])
            else:
                t = k.add((positions[f, p, 0], positions[f, p, 1], positions[f, p, 2]),
                          k.qrot((world[f, p, 0], world[f, p, 1], world[f, p, 2], world[f, p, 3]), (offsets[j, 0], offsets[j, 1], offsets[j, 2])))
            for i in range(3):
                positions[f, j, i] = t[i]


@njit(cache=True, nogil=True)
def _locals_kernel(parents, world, local):  # type: ignore[no-untyped-def]
    """Local rotations ``(F, J, 4)`` into ``local`` from world ones: a root's is its world rotation."""
    for f in range(world.shape[0]):
        for j in range(world.shape[1]):
            q = (world[f, j, 0], world[f, j, 1], world[f, j, 2], world[f, j, 3])
            p = parents[j]
            if p >= 0:
                q = k.qmul(k.qconj((world[f, p, 0], world[f, p, 1], world[f, p, 2], world[f, p, 3])), q)
            q = k.qnormalize(q)
            for i in range(4):
                local[f, j, i] = q[i]


def _assemble(rig_motion: Motion, character: Character, world: np.ndarray, hips: np.ndarray, root_motion: RootMotion) -> Motion:
    """The character's motion from its joints' world rotations ``(F, J, 4)`` and the hips' path ``(F, 3)``."""
    skeleton = character.bind.skeleton
    parents = np.asarray(skeleton.parents)
    pelvis = character.pelvis
    bind_pos = character.bind_pos
    local = np.empty_like(world)
    _locals_kernel(parents.astype(np.int64), world, local)
    travel = np.zeros_like(hips)
    if root_motion == "in_place":
        travel[:, [0, 2]] = hips[:, [0, 2]] - bind_pos[pelvis, [0, 2]]
    translations = None if character.bind.local_translations_m is None else np.broadcast_to(character.bind.joint_translations_m()[0], local.shape[:2] + (3,)).copy()
    if pelvis == 0:
        root = hips - travel
        if translations is not None:
            translations[:, 0] = root
    else:  # a root bone above the hips: it carries the travel taken off them
        root = bind_pos[0] + travel
        parent = parents[pelvis]
        translations = np.broadcast_to(character.bind.joint_translations_m()[0], local.shape[:2] + (3,)).copy()
        translations[:, pelvis] = rot.rotate(rot.conjugate(world[:, parent]), hips - (bind_pos[parent] + travel))
        translations[:, 0] = root
    return Motion(
        name=rig_motion.name,
        skeleton=skeleton,
        frame_time_s=rig_motion.frame_time_s,
        root_translation_m=root,
        local_rotations_quat_wxyz=local,
        local_translations_m=translations,
        source=character.bind.source,
        mesh=character.bind.mesh,
    )
