"""The user's character in the preview (``[stages.preview] body = "target"``): its skinned mesh
drawn as a MuJoCo skin instead of the rig's capsules.

The character's mesh (or, for a character without one, a capsule body on its skeleton, as the
writers give it) becomes a skin bound to one mocap body per joint its skin binds; each frame, the
mocap bodies are put where the character's joints are (:func:`bone_poses`) and MuJoCo deforms the
skin (linear blend, each vertex's four largest influences). MuJoCo's frame is +Z up: points go
through :data:`~mocap.stages.track.body.TO_MUJOCO`, rotations are premultiplied by its quaternion
(a skin only needs the bodies' turns from their bind pose, which that keeps).

Shapes: ``F`` frames, ``K`` bound joints, ``V`` vertices, ``T`` triangles.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.kinematics import forward_kinematics
from mocap.pipeline.mesh import SkinnedMesh
from mocap.pipeline.motion import Motion

__all__ = ["Skin", "add_skin", "bone_poses", "joint_path", "skin_of"]

_RGBA = (0.78, 0.72, 0.66, 1.0)


@dataclass(frozen=True)
class Skin:
    """A character's skin, in MuJoCo's frame.

    Attributes:
        joints: ``(K,)`` the character's joints the skin binds, one mocap body each.
        vertices: ``(V, 3)`` bind-pose positions. ``faces``: ``(T, 3)`` vertex indices.
        bind_pos, bind_quat: ``(K, 3)`` and ``(K, 4)`` the bound joints in the bind pose.
        vertex_ids, weights: per bound joint, its vertices and their weights.
    """

    joints: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    bind_pos: np.ndarray
    bind_quat: np.ndarray
    vertex_ids: tuple[np.ndarray, ...]
    weights: tuple[np.ndarray, ...]


def _mujoco_frame() -> tuple[np.ndarray, np.ndarray]:
    from mocap.stages.track.body import TO_MUJOCO, TO_MUJOCO_QUAT

    return TO_MUJOCO, TO_MUJOCO_QUAT


def skin_of(character: Motion) -> Skin:
    """The skin of ``character`` (a motion on the character's skeleton that carries its mesh, or
    none: then a capsule body)."""
    from mocap.converters.capsules import capsule_body

    to_mj, to_mj_quat = _mujoco_frame()
    skeleton = character.skeleton
    mesh: SkinnedMesh = character.mesh if character.mesh is not None else capsule_body(skeleton)
    joints = np.array([skeleton.index(n) for n in mesh.skin_joints], dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(mesh.face_sizes)[:-1]))
    triangles = [(mesh.corner_vertices[s], mesh.corner_vertices[s + i], mesh.corner_vertices[s + i + 1])
                 for s, n in zip(starts.tolist(), mesh.face_sizes.tolist(), strict=True) for i in range(1, n - 1)]  # fans
    indices, weights = mesh.top_influences(np.arange(len(joints)))
    vertex_ids, vertex_weights = [], []
    for k in range(len(joints)):
        vertex, slot = np.nonzero((indices == k) & (weights > 0))
        vertex_ids.append(vertex.astype(np.int64))
        vertex_weights.append(weights[vertex, slot].astype(np.float64))
    bind = mesh.bind_matrices()
    linear = bind[:, :3, :3]
    u, _, vt = np.linalg.svd(linear)
    bind_quat = rot.from_matrix(u @ vt)  # the turn of a bind matrix that may carry a scale
    return Skin(
        joints=joints,
        vertices=mesh.positions_m @ to_mj.T,
        faces=np.array(triangles, dtype=np.int64).reshape(-1, 3),
        bind_pos=bind[:, :3, 3] @ to_mj.T,
        bind_quat=rot.multiply(to_mj_quat, bind_quat),
        vertex_ids=tuple(vertex_ids),
        weights=tuple(vertex_weights),
    )


def add_skin(spec: mujoco.MjSpec, skin: Skin) -> None:
    """Mocap bodies ``skin_bone_<k>`` and the skin ``character`` bound to them, into ``spec``."""
    for k in range(len(skin.joints)):
        spec.worldbody.add_body(name=f"skin_bone_{k}", mocap=True, pos=skin.bind_pos[k].tolist(), quat=skin.bind_quat[k].tolist())
    added = spec.add_skin(name="character")
    added.vert = skin.vertices.ravel().tolist()
    added.face = skin.faces.ravel().tolist()
    added.bodyname = [f"skin_bone_{k}" for k in range(len(skin.joints))]
    added.bindpos = skin.bind_pos.ravel().tolist()
    added.bindquat = skin.bind_quat.ravel().tolist()
    added.vertid = [ids.tolist() for ids in skin.vertex_ids]
    added.vertweight = [w.tolist() for w in skin.weights]
    added.rgba = list(_RGBA)


def bone_poses(skin: Skin, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Where the skin's mocap bodies go on each frame of ``motion`` (on the character's skeleton):
    positions ``(F, K, 3)`` and orientations ``(F, K, 4)``, MuJoCo's frame."""
    to_mj, to_mj_quat = _mujoco_frame()
    positions, rotations = forward_kinematics(motion)
    return positions[:, skin.joints] @ to_mj.T, rot.multiply(to_mj_quat, rotations[:, skin.joints])


def joint_path(motion: Motion, joint: int) -> np.ndarray:
    """Where ``joint`` of ``motion`` is on each frame, ``(F, 3)``, MuJoCo's frame."""
    to_mj, _ = _mujoco_frame()
    return forward_kinematics(motion)[0][:, joint] @ to_mj.T
