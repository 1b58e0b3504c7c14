"""From the simulation back to mocap: recorded states to a rig Motion, and the tracking measures."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.joints import compose_angles
from mocap.pipeline.motion import Motion

from .body import ROOT_POS, ROOT_QUAT, TO_MUJOCO, Character, rotations_from_mujoco
from .reference import Reference, body_positions, model_states

__all__ = ["to_motion", "body_positions", "reference_qpos"]


def reference_qpos(character: Character, reference: Reference) -> np.ndarray:
    """``(T, nq)`` states that put the character exactly on the reference."""
    return model_states(character, reference.root_pos, reference.root_quat, reference.q)


def _local_rotations(character: Character, qpos: np.ndarray) -> np.ndarray:
    """Bone local rotations ``(T, B, 4)`` in MuJoCo's frame from hinge angles (root: its ball)."""
    local = compose_angles(qpos[:, character.qpos_adr], character.dof_bone, character.dof_axes, len(character.bones))
    local[:, 0] = qpos[:, ROOT_QUAT]
    return local


def to_motion(character: Character, qpos: np.ndarray, tick_dt: float, template: Motion) -> Motion:
    """The recorded states, resampled to ``template``'s frame times, as a Motion on its skeleton."""
    ticks = qpos.shape[0]
    frame_dt = float(template.frame_time_s)
    times = np.arange(template.num_frames) * frame_dt
    # Each frame from the two ticks around it: linear in position, normalised lerp in rotation.
    x = np.clip(times / tick_dt, 0, ticks - 1)
    lo = np.floor(x).astype(int)
    hi = np.minimum(lo + 1, ticks - 1)
    u = (x - lo)[:, None]
    local = _local_rotations(character, qpos)
    a, b = local[lo], local[hi]
    b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    blended = rot.normalize(a * (1 - u[..., None]) + b * u[..., None])
    ours = rotations_from_mujoco(blended)
    root = (qpos[lo, ROOT_POS] * (1 - u) + qpos[hi, ROOT_POS] * u) @ TO_MUJOCO  # back to mocap's frame
    return Motion(
        name=template.name,
        skeleton=template.skeleton,
        frame_time_s=Fraction(template.frame_time_s),
        root_translation_m=root,
        local_rotations_quat_wxyz=ours,
        source=template.source.on_new_skeleton(simulated="mujoco"),
    )
