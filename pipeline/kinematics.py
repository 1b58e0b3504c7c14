"""Forward kinematics, vectorised over frames: world positions and rotations of every joint."""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from .errors import MotionError
from .mesh import SkinnedMesh
from .motion import Motion
from .rotations import FloatArray
from .skeleton import Skeleton

__all__ = ["forward_kinematics", "rest_pose", "end_site_positions", "world_positions", "skinned_vertices", "transforms", "bind_matrices"]


def _chain(
    parents: tuple[int, ...], local_rot: FloatArray, local_pos: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """World (positions, rotations) from local ones; leading axes are broadcast, joints on axis -2."""
    world_pos = np.empty_like(local_pos)
    world_rot = np.empty_like(local_rot)
    for j, p in enumerate(parents):
        if p < 0:
            world_rot[..., j, :] = local_rot[..., j, :]
            world_pos[..., j, :] = local_pos[..., j, :]
        else:
            world_rot[..., j, :] = rot.multiply(world_rot[..., p, :], local_rot[..., j, :])
            world_pos[..., j, :] = world_pos[..., p, :] + rot.rotate(world_rot[..., p, :], local_pos[..., j, :])
    return world_pos, world_rot


def forward_kinematics(motion: Motion) -> tuple[FloatArray, FloatArray]:
    """World joint positions ``(F, J, 3)`` in meters and rotations ``(F, J, 4)`` (w, x, y, z)."""
    return _chain(motion.skeleton.parents, motion.local_rotations_quat_wxyz, motion.joint_translations_m())


def world_positions(motion: Motion) -> FloatArray:
    """World joint positions ``(F, J, 3)`` followed by end sites: ``(F, J + E, 3)``."""
    pos, wrot = forward_kinematics(motion)
    return np.concatenate((pos, end_site_positions(motion.skeleton, pos, wrot)), axis=1)


def skinned_vertices(motion: Motion) -> FloatArray:
    """Vertex positions ``(F, V, 3)`` of the motion's skinned mesh on every frame (linear blend)."""
    if motion.mesh is None:
        raise MotionError(f"motion {motion.name!r}: has no mesh")
    return motion.mesh.deformed(transforms(*forward_kinematics(motion)), motion.skeleton.names)


def transforms(positions: FloatArray, rotations: FloatArray) -> FloatArray:
    """4x4 rigid transforms ``(..., 4, 4)`` of positions ``(..., 3)`` and rotations ``(..., 4)``."""
    out = np.zeros(np.shape(positions)[:-1] + (4, 4))
    out[..., :3, :3] = rot.to_matrix(rotations)
    out[..., :3, 3] = positions
    out[..., 3, 3] = 1.0
    return out


def bind_matrices(skeleton: Skeleton, mesh: SkinnedMesh) -> FloatArray:
    """World matrices ``(J, 4, 4)`` of every joint at bind time: the mesh's bind pose for the joints
    its skin binds, the rest pose for the others."""
    out = transforms(*rest_pose(skeleton))
    for name, matrix in zip(mesh.skin_joints, mesh.bind_world):
        out[skeleton.index(name)] = matrix
    return out


def rest_pose(skeleton: Skeleton) -> tuple[FloatArray, FloatArray]:
    """World joint positions ``(J, 3)`` and rotations ``(J, 4)`` of the rest pose."""
    return _chain(skeleton.parents, np.asarray(skeleton.rest_rotations_quat_wxyz), np.asarray(skeleton.offsets_m))


def end_site_positions(skeleton: Skeleton, world_pos: FloatArray, world_rot: FloatArray) -> FloatArray:
    """World end-site positions ``(..., E, 3)`` from world joint positions and rotations."""
    idx = list(skeleton.end_site_parents)
    return world_pos[..., idx, :] + rot.rotate(world_rot[..., idx, :], np.asarray(skeleton.end_site_offsets_m))
