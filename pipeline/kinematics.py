"""Forward kinematics: world positions and rotations of every joint, compiled over frames and joints
(:func:`mocap.pipeline.kernels.forward_kinematics_kernel`).
"""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from .errors import MotionError
from .memo import per_object
from .mesh import SkinnedMesh
from .motion import Motion
from .rotations import FloatArray, IntArray
from .skeleton import Skeleton

__all__ = ["forward_kinematics", "world_points", "rest_pose", "end_site_positions", "world_positions", "skinned_vertices", "transforms", "bind_matrices"]


def _chain(parents: tuple[int, ...], local_rot: FloatArray, local_pos: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World (positions, rotations) from local ones; leading axes are broadcast, joints on axis -2."""
    from .kernels import forward_kinematics_kernel

    local_rot = np.asarray(local_rot, dtype=np.float64)
    local_pos = np.asarray(local_pos, dtype=np.float64)
    shape = np.broadcast_shapes(local_rot.shape[:-1], local_pos.shape[:-1])
    joints = shape[-1]
    rows = int(np.prod(shape[:-1], dtype=np.int64))
    rotations = np.ascontiguousarray(np.broadcast_to(local_rot, shape + (4,))).reshape(rows, joints, 4)
    translations = np.ascontiguousarray(np.broadcast_to(local_pos, shape + (3,))).reshape(rows, joints, 3)
    world_pos = np.empty((rows, joints, 3))
    world_rot = np.empty((rows, joints, 4))
    forward_kinematics_kernel(np.asarray(parents, dtype=np.int64), rotations, translations, world_pos, world_rot)
    return world_pos.reshape(shape + (3,)), world_rot.reshape(shape + (4,))


def forward_kinematics(motion: Motion) -> tuple[FloatArray, FloatArray]:
    """World joint positions ``(F, J, 3)`` in meters and rotations ``(F, J, 4)`` (w, x, y, z)."""
    return _chain(motion.skeleton.parents, motion.local_rotations_quat_wxyz, motion.joint_translations_m())


def world_positions(motion: Motion) -> FloatArray:
    """World joint positions ``(F, J, 3)`` followed by end sites: ``(F, J + E, 3)``."""
    return world_points(motion)[0]


def world_points(motion: Motion) -> tuple[FloatArray, FloatArray]:
    """World points ``(F, J + E, 3)`` (joints then end sites) and joint rotations ``(F, J, 4)``,
    in one compiled pass."""
    from .kernels import world_points_kernel

    skeleton = motion.skeleton
    parents, site_parents, site_offsets, offsets = _chain_tables(skeleton)
    rotations = np.ascontiguousarray(motion.local_rotations_quat_wxyz, dtype=np.float64)
    frames, joints = rotations.shape[0], skeleton.num_joints
    points = np.empty((frames, joints + len(site_parents), 3))
    world_rot = np.empty((frames, joints, 4))
    if motion.local_translations_m is not None:  # the root row is not read
        offsets = np.ascontiguousarray(motion.local_translations_m, dtype=np.float64)
    world_points_kernel(parents, rotations, offsets, np.ascontiguousarray(motion.root_translation_m, dtype=np.float64), site_parents, site_offsets,
                        points, world_rot)
    return points, world_rot


@per_object(maxsize=64)
def _chain_tables(skeleton: Skeleton) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """A skeleton's parents ``(J,)``, end-site parents ``(E,)`` and offsets ``(E, 3)``, and its
    joint offsets ``(1, J, 3)``, as the kernels read them (worked out once per skeleton)."""
    tables = (np.array(skeleton.parents, dtype=np.int64), np.array(skeleton.end_site_parents, dtype=np.int64),
              np.array(skeleton.end_site_offsets_m, dtype=np.float64).reshape(-1, 3), np.array(skeleton.offsets_m, dtype=np.float64)[None])
    for table in tables:
        table.setflags(write=False)
    return tables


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
    for name, matrix in zip(mesh.skin_joints, mesh.bind_matrices()):
        out[skeleton.index(name)] = matrix
    return out


def rest_pose(skeleton: Skeleton) -> tuple[FloatArray, FloatArray]:
    """World joint positions ``(J, 3)`` and rotations ``(J, 4)`` of the rest pose."""
    return _chain(skeleton.parents, np.asarray(skeleton.rest_rotations_quat_wxyz), np.asarray(skeleton.offsets_m))


def end_site_positions(skeleton: Skeleton, world_pos: FloatArray, world_rot: FloatArray) -> FloatArray:
    """World end-site positions ``(..., E, 3)`` from world joint positions and rotations."""
    from .kernels import end_sites_kernel

    world_pos = np.asarray(world_pos, dtype=np.float64)
    shape = world_pos.shape[:-2]
    rows = int(np.prod(shape, dtype=np.int64))
    sites = len(skeleton.end_site_parents)
    out = np.empty((rows, sites, 3))
    if sites:
        end_sites_kernel(np.ascontiguousarray(world_pos).reshape(rows, -1, 3), np.ascontiguousarray(world_rot, dtype=np.float64).reshape(rows, -1, 4),
                         np.asarray(skeleton.end_site_parents, dtype=np.int64), np.ascontiguousarray(skeleton.end_site_offsets_m, dtype=np.float64), out)
    return out.reshape(shape + (sites, 3))
