"""Forward kinematics, vectorised over frames and over the joints of each depth of the tree:
world positions and rotations of every joint.

A skeleton's joints are grouped by depth (the root 0, its children 1, ...); each depth is one
vectorised step over every frame and every joint of that depth, so a 100-joint skeleton that is
15 joints deep costs 15 steps, not 100.
"""

from __future__ import annotations

import functools

import numpy as np

from . import rotations as rot
from .errors import MotionError
from .mesh import SkinnedMesh
from .motion import Motion
from .rotations import FloatArray
from .skeleton import Skeleton

__all__ = ["forward_kinematics", "depth_levels", "rest_pose", "end_site_positions", "world_positions", "skinned_vertices", "transforms", "bind_matrices"]


@functools.lru_cache(maxsize=256)
def depth_levels(parents: tuple[int, ...]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The joints of each depth and their parents, root depth first (parents come before
    children, as :class:`~mocap.pipeline.skeleton.Skeleton` keeps them)."""
    depth: list[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    levels = []
    for d in range(max(depth, default=-1) + 1):
        joints = np.array([j for j, k in enumerate(depth) if k == d], dtype=np.intp)
        levels.append((joints, np.array([parents[j] for j in joints], dtype=np.intp)))
    return tuple(levels)


def _chain(
    parents: tuple[int, ...], local_rot: FloatArray, local_pos: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """World (positions, rotations) from local ones; leading axes are broadcast, joints on axis -2."""
    local_rot = np.asarray(local_rot, dtype=np.float64)
    local_pos = np.asarray(local_pos, dtype=np.float64)
    shape = np.broadcast_shapes(local_rot.shape[:-1], local_pos.shape[:-1])
    world_pos = np.empty(shape + (3,))
    world_rot = np.empty(shape + (4,))
    local_rot = np.broadcast_to(local_rot, shape + (4,))
    local_pos = np.broadcast_to(local_pos, shape + (3,))
    for depth, (joints, ups) in enumerate(depth_levels(tuple(parents))):
        if depth == 0:
            world_rot[..., joints, :] = local_rot[..., joints, :]
            world_pos[..., joints, :] = local_pos[..., joints, :]
            continue
        parent_rot = world_rot[..., ups, :]
        world_rot[..., joints, :] = rot.multiply(parent_rot, local_rot[..., joints, :])
        world_pos[..., joints, :] = world_pos[..., ups, :] + rot.rotate(parent_rot, local_pos[..., joints, :])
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
