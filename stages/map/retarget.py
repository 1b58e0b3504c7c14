"""Retarget a source motion onto the rig from world bone directions, never from local angles.

The phases, each in its module and each testable on its own:

1. and 2. :mod:`.aims`: the world rotation each rig bone aims for, the trunk then the limbs, from
   the source's bone directions and the turns of its neutral pose;
3. :mod:`.legs`: the pelvis takes over what the hips cannot do, the root follows the source's hips
   scaled by the ratio of leg lengths, the clip stands on the floor, and each leg is solved by
   two-bone IK for an ankle that keeps planted feet planted;
4. :mod:`.projection`: the rotations on the rig's joints, within their limits;
5. :mod:`.feet`: the body slides to put planted feet back on their marks where a limit kept them
   off, and rises where a sole is still below the floor.

Rest-pose conventions (T, A, arms along X, folded zero poses) do not matter: everything is read
from the clip's world pose and its standing reference (:mod:`.reference`). Each phase works out
the clip's constants with NumPy and goes through the frames in compiled code
(:mod:`mocap.pipeline.kernels`): a clip has a few hundred frames and a phase thousands of small
steps per frame, which NumPy would pay for call by call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig
from mocap.pipeline.skeleton import Skeleton

from .aims import aim_bones
from .feet import correct_feet
from .inputs import SourceSegments, retarget_inputs
from .legs import place_legs
from .mapping import Mapping
from .projection import project
from .reference import Reference, SourcePose, clip_reference, source_pose

__all__ = ["Retargeted", "retarget"]


@dataclass(frozen=True)
class Retargeted:
    """A retargeted clip.

    Attributes:
        motion: the clip on the rig.
        clamped_frames: rig bone -> frames on which a joint limit clamped it.
        scale: rig size / source size (leg lengths).
        planted: side -> ``(F,)`` the frames its source foot is planted.
    """

    motion: Motion
    clamped_frames: dict[str, int]
    scale: float
    planted: dict[str, np.ndarray]


def retarget(
    source: Motion, mapping: Mapping, rig: Rig, *, scale_to_source: bool = False, pose: SourcePose | None = None, reference: Reference | None = None,
    planted: dict[str, np.ndarray] | None = None, segments: SourceSegments | None = None,
) -> Retargeted:
    """The source motion on the rig (see the module docstring). ``pose``: the source's world pose
    when the caller has it (:func:`~.reference.source_pose`); ``reference``: the standing reference
    to measure its turns from (:func:`~.reference.take_reference`; default: taken from the clip);
    ``planted``: side -> the frames its source foot is planted (:func:`~.inputs.feet_planted`),
    and ``segments``, the pose's :func:`~.inputs.source_segments`, when the caller has them."""
    pose = source_pose(source) if pose is None else pose
    dt = float(source.frame_time_s)
    if reference is None:
        reference = clip_reference(pose, mapping, source.skeleton, frame_time_s=dt)
    inputs = retarget_inputs(pose, mapping, rig, reference, frame_time_s=dt, scale_to_source=scale_to_source, planted=planted, segments=segments)
    aims = aim_bones(inputs)
    legs = place_legs(inputs, aims)
    projected = project(inputs, aims, legs)
    root = correct_feet(inputs, legs.root, legs.ankles, projected.joint_pos, projected.solved)
    skeleton = rig.skeleton() if not scale_to_source else _scaled(rig.skeleton(), inputs.offsets)
    motion = Motion(
        name=source.name,
        skeleton=skeleton,
        frame_time_s=source.frame_time_s,
        root_translation_m=root,
        local_rotations_quat_wxyz=projected.local,
        source=source.source.on_new_skeleton(mapped_from=source.skeleton.names[0]),
    )
    return Retargeted(motion=motion, clamped_frames=projected.clamped_frames, scale=inputs.ratio, planted=inputs.planted)


def _scaled(skeleton: Skeleton, offsets: np.ndarray) -> Skeleton:
    factor = float(np.linalg.norm(offsets[1:])) / max(float(np.linalg.norm(np.asarray(skeleton.offsets_m)[1:])), 1e-12)
    return Skeleton(
        names=skeleton.names,
        parents=skeleton.parents,
        offsets_m=offsets,
        end_site_parents=skeleton.end_site_parents,
        end_site_offsets_m=np.asarray(skeleton.end_site_offsets_m) * factor,
    )
