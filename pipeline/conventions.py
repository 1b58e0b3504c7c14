"""The conventions of mocap, written once.

Units and frames
    Meters and seconds. Right-handed, +Y up, the character faces +Z, its left is +X (glTF's
    convention). Converters translate units and axes at the file boundary; the physics stage maps
    this frame to MuJoCo's +Z up. Nothing inside the pipeline stores another unit or axis.

Rotations
    Unit quaternions stored (w, x, y, z), MuJoCo's order. Libraries that store (x, y, z, w) (glTF,
    scipy) are converted at the boundary only (:mod:`mocap.pipeline.rotations`).

Arrays
    Frames first. For ``F`` frames and ``J`` joints:

    - ``local_rotations_quat_wxyz``: ``(F, J, 4)``, each joint's full rotation relative to its
      parent's frame (the rest pose's are ``Skeleton.rest_rotations_quat_wxyz``, identity for BVH).
    - ``root_translation_m``: ``(F, 3)``, the root joint's position in the world.
    - ``offsets_m``: ``(J, 3)``, each joint's rest position in its parent's frame.
    - world positions ``(F, J, 3)`` and world rotations ``(F, J, 4)`` from forward kinematics.

    Names say representation and unit (``quat_wxyz``, ``pos_m``, ``euler_rad``); docstrings say shapes.

The 18-bone rig
    Bone names used in configs, reports and exported rig skeletons (parents before children)::

        hip (root)
          hip_to_torso
            torso
              neck                     (carries the head's shape)
              left_shoulder  > left_upper_arm  > left_lower_arm  > left_hand
              right_shoulder > right_upper_arm > right_lower_arm > right_hand
          left_upper_leg  > left_lower_leg  > left_foot
          right_upper_leg > right_lower_leg > right_foot

    Each bone's origin is the joint where it meets its parent (``left_lower_leg`` starts at the knee).
"""

from __future__ import annotations

import numpy as np

#: World up axis of the internal frame.
UP = np.array([0.0, 1.0, 0.0])
#: Direction the character faces in the internal frame.
FORWARD = np.array([0.0, 0.0, 1.0])
#: The character's left in the internal frame.
LEFT = np.array([1.0, 0.0, 0.0])

#: The 18 rig bones, parents before children.
RIG_BONES: tuple[str, ...] = (
    "hip",
    "hip_to_torso",
    "torso",
    "neck",
    "left_shoulder",
    "left_upper_arm",
    "left_lower_arm",
    "left_hand",
    "right_shoulder",
    "right_upper_arm",
    "right_lower_arm",
    "right_hand",
    "left_upper_leg",
    "left_lower_leg",
    "left_foot",
    "right_upper_leg",
    "right_lower_leg",
    "right_foot",
)

#: Parent of each rig bone (``None`` for the root).
RIG_PARENTS: dict[str, str | None] = {
    "hip": None,
    "hip_to_torso": "hip",
    "torso": "hip_to_torso",
    "neck": "torso",
    "left_shoulder": "torso",
    "left_upper_arm": "left_shoulder",
    "left_lower_arm": "left_upper_arm",
    "left_hand": "left_lower_arm",
    "right_shoulder": "torso",
    "right_upper_arm": "right_shoulder",
    "right_lower_arm": "right_upper_arm",
    "right_hand": "right_lower_arm",
    "left_upper_leg": "hip",
    "left_lower_leg": "left_upper_leg",
    "left_foot": "left_lower_leg",
    "right_upper_leg": "hip",
    "right_lower_leg": "right_upper_leg",
    "right_foot": "right_lower_leg",
}

#: The six segments of the three-level tracking method.
SEGMENTS: dict[str, tuple[str, ...]] = {
    "head": ("neck",),
    "torso": ("hip", "hip_to_torso", "torso"),
    "left_arm": ("left_shoulder", "left_upper_arm", "left_lower_arm", "left_hand"),
    "right_arm": ("right_shoulder", "right_upper_arm", "right_lower_arm", "right_hand"),
    "left_leg": ("left_upper_leg", "left_lower_leg", "left_foot"),
    "right_leg": ("right_upper_leg", "right_lower_leg", "right_foot"),
}

#: Meters per unit for the length units mocap understands.
METERS_PER_UNIT: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "ft": 0.3048,
    # CMU's motion-capture unit: the cgspeed conversions scale by this to get meters.
    "cmu": 0.056444,
    # CMU units x 100: the CMU FBX conversions (they declare centimetres).
    "cmu_cm": 0.00056444,
}
