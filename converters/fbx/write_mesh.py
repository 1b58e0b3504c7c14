"""The skinned mesh part of a binary FBX: geometry, material, skin, clusters and bind pose.

What is written for a :class:`~mocap.pipeline.mesh.SkinnedMesh`:

- ``Geometry`` (``Mesh``): ``Vertices``, ``PolygonVertexIndex`` (the last corner of each polygon
  stored as ``-index - 1``), per-corner normals (``ByPolygonVertex``, ``Direct``), UVs
  (``ByPolygonVertex``, ``IndexToDirect``), material per polygon (``ByPolygon``), and the
  ``Layer`` that lists them;
- a ``Model`` (``Mesh``) with an identity transform: the vertices are already in world space;
- one ``Material`` per material name;
- a ``Deformer`` (``Skin``) and per bound joint a ``SubDeformer`` (``Cluster``) with its vertex
  ``Indexes`` and ``Weights``, ``Transform`` (from the mesh's space to the joint's at bind time:
  the inverse of the next, since the mesh's transform is the identity; Maya's files and ufbx read
  it so) and ``TransformLink`` (the joint's world matrix at bind time);
- a ``Pose`` (``BindPose``) with the mesh's and every joint's world matrix at bind time.

Matrices are stored as FBX does, translation in elements 12 to 14.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from mocap.pipeline.mesh import SkinnedMesh

from .binary import Int64, Node
from .document import P

__all__ = ["add_mesh"]


def _fbx_matrix(m: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(m.T).reshape(16).astype("<f8")


def add_mesh(
    mesh: SkinnedMesh,
    *,
    objects: Node,
    connections: Node,
    ids: Iterator[int],
    joint_ids: dict[str, int],
    joint_bind: dict[str, np.ndarray],
    to_file: np.ndarray,
    length_scale: float,
) -> dict[str, int]:
    """Add ``mesh`` to the ``objects`` and ``connections`` records; returns object counts by kind.

    ``to_file`` ``(3, 3)`` turns mocap's axes into the file's and ``length_scale`` is file units
    per meter; ``joint_ids`` are the joints' Model ids and ``joint_bind`` their world matrices at
    bind time (meters, mocap axes; :func:`~mocap.pipeline.kinematics.bind_matrices`).
    """
    basis = np.eye(4)
    basis[:3, :3] = to_file * length_scale
    unbasis = np.linalg.inv(basis)

    def matrix_to_file(m: np.ndarray) -> np.ndarray:
        return basis @ m @ unbasis

    positions = mesh.positions_m @ to_file.T * length_scale
    corners = mesh.corner_vertices.astype(np.int64).copy()
    ends = np.cumsum(mesh.face_sizes) - 1
    corners[ends] = -corners[ends] - 1
    geometry_id, model_id = Int64(next(ids)), Int64(next(ids))
    geometry = objects.add("Geometry", geometry_id, f"{mesh.name}\x00\x01Geometry", "Mesh", scope=True)
    geometry.add("GeometryVersion", 124)
    geometry.add("Vertices", positions.reshape(-1).astype("<f8"))
    geometry.add("PolygonVertexIndex", corners.astype("<i4"))
    layer_elements = []
    if mesh.normals is not None:
        element = geometry.add("LayerElementNormal", 0)
        element.add("Version", 102)
        element.add("Name", "")
        element.add("MappingInformationType", "ByPolygonVertex")
        element.add("ReferenceInformationType", "Direct")
        element.add("Normals", (mesh.normals @ to_file.T).reshape(-1).astype("<f8"))
        layer_elements.append("LayerElementNormal")
    if mesh.uvs is not None:
        values, index = np.unique(mesh.uvs, axis=0, return_inverse=True)
        element = geometry.add("LayerElementUV", 0)
        element.add("Version", 101)
        element.add("Name", "UVMap")
        element.add("MappingInformationType", "ByPolygonVertex")
        element.add("ReferenceInformationType", "IndexToDirect")
        element.add("UV", values.reshape(-1).astype("<f8"))
        element.add("UVIndex", index.reshape(-1).astype("<i4"))
        layer_elements.append("LayerElementUV")
    if mesh.materials:
        element = geometry.add("LayerElementMaterial", 0)
        element.add("Version", 101)
        element.add("Name", "")
        element.add("MappingInformationType", "ByPolygon")
        element.add("ReferenceInformationType", "IndexToDirect")
        element.add("Materials", mesh.polygon_materials().astype("<i4"))
        layer_elements.append("LayerElementMaterial")
    layer = geometry.add("Layer", 0)
    layer.add("Version", 100)
    for kind in layer_elements:
        entry = layer.add("LayerElement")
        entry.add("Type", kind)
        entry.add("TypedIndex", 0)

    model = objects.add("Model", model_id, f"{mesh.name}\x00\x01Model", "Mesh", scope=True)
    model.add("Version", 232)
    props = model.add("Properties70")
    P(props, "InheritType", "enum", "", "", 1)  # the template's default (0, RrSs) is refused by some readers
    P(props, "DefaultAttributeIndex", "int", "Integer", "", 0)
    P(props, "Lcl Translation", "Lcl Translation", "", "A+", 0.0, 0.0, 0.0)
    P(props, "Lcl Rotation", "Lcl Rotation", "", "A+", 0.0, 0.0, 0.0)
    P(props, "Lcl Scaling", "Lcl Scaling", "", "A+", 1.0, 1.0, 1.0)
    model.add("MultiLayer", 0)
    model.add("MultiTake", 0)
    model.add("Shading", True)
    model.add("Culling", "CullingOff")
    connections.add("C", "OO", geometry_id, model_id)
    connections.add("C", "OO", model_id, Int64(0))
    for name in mesh.materials:
        material_id = Int64(next(ids))
        material = objects.add("Material", material_id, f"{name}\x00\x01Material", "", scope=True)
        material.add("Version", 102)
        material.add("ShadingModel", "lambert")
        material.add("MultiLayer", 0)
        props = material.add("Properties70")
        P(props, "DiffuseColor", "Color", "", "A", 0.8, 0.8, 0.8)
        connections.add("C", "OO", material_id, model_id)

    skin_id = Int64(next(ids))
    skin = objects.add("Deformer", skin_id, f"{mesh.name}\x00\x01Deformer", "Skin", scope=True)
    skin.add("Version", 101)
    skin.add("Link_DeformAcuracy", 50.0)
    connections.add("C", "OO", skin_id, geometry_id)
    identity = _fbx_matrix(np.eye(4))
    bind_file = {name: matrix_to_file(m) for name, m in joint_bind.items()}
    weight_joint, weight_vertex, weight_value = mesh.influences()
    for j, name in enumerate(mesh.skin_joints):
        mine = weight_joint == j
        cluster_id = Int64(next(ids))
        cluster = objects.add("Deformer", cluster_id, f"{name}\x00\x01SubDeformer", "Cluster", scope=True)
        cluster.add("Version", 100)
        cluster.add("UserData", "", "")
        cluster.add("Indexes", weight_vertex[mine].astype("<i4"))
        cluster.add("Weights", weight_value[mine].astype("<f8"))
        cluster.add("Transform", _fbx_matrix(np.linalg.inv(bind_file[name])))  # mesh to bone at bind time
        cluster.add("TransformLink", _fbx_matrix(bind_file[name]))
        connections.add("C", "OO", cluster_id, skin_id)
        connections.add("C", "OO", joint_ids[name], cluster_id)

    pose_id = Int64(next(ids))
    pose = objects.add("Pose", pose_id, "BindPose\x00\x01Pose", "BindPose", scope=True)
    pose.add("Type", "BindPose")
    pose.add("Version", 100)
    pose.add("NbPoseNodes", 1 + len(joint_ids))
    entry = pose.add("PoseNode")
    entry.add("Node", model_id)
    entry.add("Matrix", identity)
    for name, joint_id in joint_ids.items():
        entry = pose.add("PoseNode")
        entry.add("Node", joint_id)
        entry.add("Matrix", _fbx_matrix(bind_file[name]))
    return {"Geometry": 1, "Model": 1, "Material": len(mesh.materials), "Deformer": 1 + len(mesh.skin_joints), "Pose": 1}
