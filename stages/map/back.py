"""Map back: a rig motion (typically the physics result) onto the source's own skeleton.

Mapping the source gave each rig bone a reference world rotation ``M_b(t)``: the mapped rig
motion, on the rig's joints and within its limits. The rig motion to export has its own world
rotations ``R_b(t)``; their difference ``C_b = R_b M_b^-1`` is what the physics changed. Each
source joint mapped to ``b`` turns by it in the world, ``W_j(t) = C_b(t) W_src_j(t)``, so the
source keeps everything the rig cannot represent (a neck and a head in one rig bone, the foot's
own yaw, several spine joints, a pose past the rig's limits) and gains what the rig did
differently. Unmapped joints (fingers, toes, props) and the clavicles keep the source's own
animation. The root follows the source's, moved by how far the rig's root strays from where
mapping the source put it, scaled back to the source's size. A rig motion that is the mapping
itself comes back as the source exactly.

(The difference was once taken from the rig's aims before the projection onto its joints: then
what the projection dropped, such as the foot's yaw, was dropped from the source too, and a foot
came back up to 14 degrees off on the round trip.)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import StageError
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig

from .mapping import Mapping
from .reference import Reference
from .retarget import retarget

__all__ = ["to_source"]

#: Rig bones whose source joints keep their own motion: the rig's clavicles also carry what the
#: shoulders' limits cannot (see retarget), so they are no measure of the source's.
_OWN_MOTION = ("left_shoulder", "right_shoulder")


def to_source(rig_motion: Motion, source: Motion, mapping: Mapping, rig: Rig, *, scale_to_source: bool = False, reference: Reference | None = None) -> Motion:
    """``rig_motion`` ``(F frames)`` on ``source``'s skeleton; ``source`` has the same ``F`` frames.
    ``reference``: the one the mapping used (its report's), so that the mapping is made again exactly."""
    if rig_motion.num_frames != source.num_frames:
        raise StageError(f"export: the rig motion has {rig_motion.num_frames} frames, its source {source.num_frames}; expected the same")
    skeleton = source.skeleton
    names = [b.name for b in rig.bones]
    mirrored = retarget(source, mapping, rig, scale_to_source=scale_to_source, reference=reference)
    rig_world = forward_kinematics(rig_motion)[1]
    mapped_world = forward_kinematics(mirrored.motion)[1]
    change = rot.multiply(rig_world, rot.conjugate(mapped_world))  # C_b, (F, B, 4)
    owner = {j: names.index(bone) for bone, chain in mapping.chains.items() for j in chain if bone not in _OWN_MOTION}
    source_world = forward_kinematics(source)[1]
    local_src = np.asarray(source.local_rotations_quat_wxyz)
    frames = rig_motion.num_frames
    world = np.empty((frames, skeleton.num_joints, 4))
    local = np.empty_like(world)
    for j, parent in enumerate(skeleton.parents):
        if j in owner:
            world[:, j] = rot.multiply(change[:, owner[j]], source_world[:, j])
            local[:, j] = world[:, j] if parent < 0 else rot.multiply(rot.conjugate(world[:, parent]), world[:, j])
        else:
            local[:, j] = local_src[:, j]
            world[:, j] = local[:, j] if parent < 0 else rot.multiply(world[:, parent], local[:, j])
    root = np.asarray(source.root_translation_m) + (np.asarray(rig_motion.root_translation_m) - np.asarray(mirrored.motion.root_translation_m)) / mirrored.scale
    return dataclasses.replace(source, root_translation_m=root, local_rotations_quat_wxyz=rot.normalize(local))
