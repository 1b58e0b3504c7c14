"""A visible body for a skeleton that has no mesh: a capsule per bone, rigidly skinned.

Each joint gets a capsule from its position to each child joint (or end site) in the rest pose,
built with ``trimesh`` and bound with weight 1 to that joint, so any viewer shows the skeleton
moving as a body. The rig's bones use the radii of the rig's collision shapes; other skeletons a
radius of an eighth of the bone's length (1.5 to 6 cm).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import ConfigError
from mocap.pipeline.kinematics import rest_pose, transforms
from mocap.pipeline.mesh import SkinnedMesh
from mocap.pipeline.skeleton import Skeleton

__all__ = ["capsule_body", "rig_radii"]

_INSTALL_HINT = "pip install trimesh"


def rig_radii(skeleton: Skeleton) -> dict[str, float]:
    """Capsule radii by joint name when ``skeleton`` is the 18-bone rig's, else ``{}``."""
    from mocap.pipeline.rig import load_rig

    rig = load_rig("paper18")
    if tuple(b.name for b in rig.bones) != skeleton.names:
        return {}
    return {b.name: b.shape.radius_m for b in rig.bones if b.shape is not None and b.shape.radius_m > 0}


def _along(direction: np.ndarray) -> np.ndarray:
    """A rotation matrix ``(3, 3)`` taking +Z onto ``direction`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, direction)
    s = float(np.linalg.norm(axis))
    if s < 1e-9:
        return np.eye(3) if direction[2] > 0 else np.diag([1.0, -1.0, -1.0])
    angle = np.arctan2(s, float(direction @ z))
    return rot.to_matrix(rot.from_axis_angle(axis / s, np.array(angle)))


def capsule_body(skeleton: Skeleton, radii: Mapping[str, float] | None = None) -> SkinnedMesh:
    """Capsules for every bone of ``skeleton`` in its rest pose, each bound to its joint."""
    try:
        import trimesh
    except ImportError:
        raise ConfigError(f"a capsule body needs the trimesh package; install it with `{_INSTALL_HINT}`") from None
    radii = dict(radii or {})
    pos, quat = rest_pose(skeleton)
    world_rot = rot.to_matrix(quat)
    tips: dict[int, list[np.ndarray]] = {j: [] for j in range(skeleton.num_joints)}
    for j, parent in enumerate(skeleton.parents):
        if parent >= 0:
            tips[parent].append(pos[j])
    for parent, offset in zip(skeleton.end_site_parents, np.asarray(skeleton.end_site_offsets_m)):
        tips[parent].append(pos[parent] + world_rot[parent] @ offset)
    vertices, faces, normals, owner = [], [], [], []
    count = 0
    for j, ends in tips.items():
        for end in ends:
            vector = end - pos[j]
            length = float(np.linalg.norm(vector))
            if length < 1e-4:
                continue
            radius = radii.get(skeleton.names[j], float(np.clip(length / 8.0, 0.015, 0.06)))
            capsule = trimesh.creation.capsule(height=max(length - 2.0 * radius, 1e-4), radius=radius, count=[10, 10])
            turn = _along(vector / length)
            vertices.append(np.asarray(capsule.vertices) @ turn.T + 0.5 * (pos[j] + end))
            normals.append(np.asarray(capsule.vertex_normals) @ turn.T)
            faces.append(np.asarray(capsule.faces) + count)
            owner.append(np.full(len(capsule.vertices), j))
            count += len(capsule.vertices)
    if not vertices:
        raise ConfigError("a capsule body needs at least one bone longer than 0.1 mm")
    positions = np.concatenate(vertices)
    corner_vertices = np.concatenate(faces).reshape(-1)
    per_vertex_normals = np.concatenate(normals)
    joint_of_vertex = np.concatenate(owner)
    used = sorted(set(joint_of_vertex.tolist()))
    slot = {j: i for i, j in enumerate(used)}
    bind = transforms(pos[used], quat[used])
    return SkinnedMesh(
        name="body",
        positions_m=positions,
        face_sizes=np.full(len(corner_vertices) // 3, 3),
        corner_vertices=corner_vertices,
        normals=per_vertex_normals[corner_vertices],
        materials=("body",),
        face_materials=np.zeros(len(corner_vertices) // 3, dtype=int),
        skin_joints=tuple(skeleton.names[j] for j in used),
        bind_world=bind,
        weight_joint=np.array([slot[j] for j in joint_of_vertex.tolist()]),
        weight_vertex=np.arange(len(positions)),
        weight_value=np.ones(len(positions)),
    )
