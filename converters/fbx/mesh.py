"""The skinned mesh of an FBX file, from its ufbx scene.

What is read
    The first mesh (of ``scene.meshes``) with a skin and an instance: its vertices in world space at bind time (meters, +Y up, as ufbx
    converts the scene), polygons as they are, per-corner normals and UVs, material names per
    polygon, and per cluster its bone's name, vertex indices, weights and the bone's world matrix
    at bind time (the mesh's geometry-to-world times the inverse of the cluster's geometry-to-bone).
    Every element (mesh, instance, material, cluster, bone) is reached through
    :class:`~.scene.FbxScene`, which keeps the ufbx bindings' reference counts straight.
"""

from __future__ import annotations

from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline.formats import Warn
from mocap.pipeline.mesh import SkinnedMesh

from .scene import FbxScene

__all__ = ["read_skinned_mesh", "ufbx_matrix"]


def read_skinned_mesh(fbx: FbxScene, path: Path, joint_names: tuple[str, ...], warn: Warn) -> SkinnedMesh | None:
    """The first skinned mesh of the scene bound to ``joint_names``, or ``None`` when there is none."""
    arrays = _extract(fbx, warn)
    if arrays is None:
        return None
    return _mesh(path, arrays, joint_names, warn)


def _mesh(path: Path, a: dict[str, np.ndarray], joint_names: tuple[str, ...], warn: Warn) -> SkinnedMesh | None:
    for key in ("geometry_to_world", "vertices", "normals", "uvs", "cluster_weights", "cluster_geometry_to_bone"):
        if not np.isfinite(a[key]).all():
            warn(f"{path.name}: mesh {str(a['name'][0])!r} has {key.replace('_', ' ')} that are not finite; read without the mesh")
            return None
    to_world = a["geometry_to_world"]
    positions = a["vertices"] @ to_world[:3, :3].T + to_world[:3, 3]
    normal_matrix = np.linalg.inv(to_world[:3, :3]).T
    normals = None
    if a["normals"].size:
        normals = a["normals"][a["normal_index"]] @ normal_matrix.T
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    uvs = a["uvs"][a["uv_index"]] if a["uvs"].size else None
    bones = [str(b) for b in a["cluster_bone"]]
    counts = a["cluster_count"]
    starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(int)
    used = [k for k in range(len(bones)) if counts[k] > 0 and np.any(a["cluster_weights"][starts[k] : starts[k] + counts[k]] > 0)]
    outside = sorted({bones[k] for k in used if bones[k] not in joint_names})
    if outside:
        warn(f"{path.name}: mesh {str(a['name'][0])!r} is skinned to bones outside the skeleton ({', '.join(outside)}); read without the mesh")
        return None
    skin_joints = tuple(dict.fromkeys(bones[k] for k in used))
    joint_of = {name: i for i, name in enumerate(skin_joints)}
    bind = np.empty((len(skin_joints), 4, 4))
    weight_joint, weight_vertex, weight_value = [], [], []
    for k in used:
        j = joint_of[bones[k]]
        bind[j] = to_world @ np.linalg.inv(a["cluster_geometry_to_bone"][k])
        bind[j, :3, :3] /= np.linalg.norm(bind[j, :3, :3], axis=0)  # ufbx's unit scale: joints are rigid
        part = slice(starts[k], starts[k] + counts[k])
        weight_joint.append(np.full(counts[k], j))
        weight_vertex.append(a["cluster_vertices"][part])
        weight_value.append(a["cluster_weights"][part])
    materials = tuple(str(m) for m in a["materials"])
    return SkinnedMesh(
        name=str(a["name"][0]),
        positions_m=positions,
        face_sizes=a["face_sizes"],
        corner_vertices=a["corner_vertices"],
        normals=normals,
        uvs=uvs,
        materials=materials,
        face_materials=a["face_materials"] if materials else None,
        skin_joints=skin_joints,
        bind_world=bind,
        weight_joint=np.concatenate(weight_joint) if used else None,
        weight_vertex=np.concatenate(weight_vertex) if used else None,
        weight_value=np.concatenate(weight_value) if used else None,
    )


def _flat(values: Any, width: int) -> np.ndarray:
    items = list(values)
    return np.fromiter(chain.from_iterable(items), dtype=np.float64, count=width * len(items)).reshape(-1, width)


def _ints(values: Any) -> np.ndarray:
    items = list(values)
    return np.fromiter(items, dtype=np.int64, count=len(items))


def ufbx_matrix(m: Any) -> np.ndarray:
    """A ufbx ``Matrix`` (four columns of ``Vec3``, which are tuples) as a 4x4 numpy array."""
    out = np.eye(4)
    for c, column in enumerate((m.c0, m.c1, m.c2, m.c3)):
        out[:3, c] = tuple(column)
    return out


def _extract(fbx: FbxScene, warn: Warn) -> dict[str, np.ndarray] | None:
    scene = fbx.scene
    meshes = [m for m in fbx.items(scene.meshes) if len(m.skin_deformers) and len(m.instances)]
    if not meshes:
        return None
    mesh = meshes[0]
    node = fbx.items(mesh.instances)[0]
    faces = list(mesh.faces)
    materials = fbx.items(mesh.materials)
    out = {
        "name": np.array([str(node.name)]),
        "geometry_to_world": ufbx_matrix(node.geometry_to_world),
        "vertices": _flat(mesh.vertices, 3),
        "face_sizes": np.array([f.num_indices for f in faces], dtype=np.int64),
        "corner_vertices": _ints(mesh.vertex_indices),
        "normals": _flat(mesh.vertex_normal.values, 3) if mesh.vertex_normal.exists else np.zeros((0, 3)),
        "normal_index": _ints(mesh.vertex_normal.indices) if mesh.vertex_normal.exists else np.zeros(0, dtype=np.int64),
        "uvs": _flat(mesh.vertex_uv.values, 2) if mesh.vertex_uv.exists else np.zeros((0, 2)),
        "uv_index": _ints(mesh.vertex_uv.indices) if mesh.vertex_uv.exists else np.zeros(0, dtype=np.int64),
        "materials": np.array([str(m.name) for m in materials] or [""])[: len(materials)],
        "face_materials": _ints(mesh.face_material) if materials else np.zeros(0, dtype=np.int64),
    }
    starts = [f.index_begin for f in faces]
    if starts != list(np.concatenate(([0], np.cumsum(out["face_sizes"])[:-1]))):
        warn(f"mesh {str(node.name)!r}: its polygons do not follow one another in its index list; read without the mesh")
        return None
    bones, counts, vertices, weights, to_bone = [], [], [], [], []
    skin = fbx.items(mesh.skin_deformers)[0]
    for cluster in fbx.items(skin.clusters):
        bone = fbx.get(cluster, "bone_node")
        bones.append("" if bone is None else str(bone.name))
        v = _ints(cluster.vertices)
        counts.append(len(v))
        vertices.append(v)
        weights.append(np.fromiter(list(cluster.weights), dtype=np.float64, count=len(v)))
        to_bone.append(ufbx_matrix(cluster.geometry_to_bone))
    out.update(
        cluster_bone=np.array(bones),
        cluster_count=np.array(counts, dtype=np.int64),
        cluster_vertices=np.concatenate(vertices) if vertices else np.zeros(0, dtype=np.int64),
        cluster_weights=np.concatenate(weights) if weights else np.zeros(0),
        cluster_geometry_to_bone=np.array(to_bone).reshape(-1, 4, 4),
    )
    return out
