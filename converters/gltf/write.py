"""glTF 2.0 writer: binary ``.glb``, or ``.gltf`` with a ``.bin`` beside it.

What is written
    A node per joint (named as the joint; rest translation and rotation as TRS), a skin over all
    of them with inverse bind matrices, a skinned mesh on a node of its own, and one animation with
    a rotation channel per joint and a translation channel for the root and any joint whose
    translation moves, sampled at every frame (LINEAR). The mesh is the motion's own (a skinned
    mesh read with the source, on its own skeleton, with its base colour textures) or, for a
    skeleton without one, a body of capsules (:mod:`.capsules`; the rig's collision radii on the
    rig).

Values
    glTF is meters, +Y up and front +Z by definition, which is mocap's frame: positions go out as
    they are, and ``stages.export.units`` and ``up_axis`` do not apply (a request for other units
    or Z-up is answered with a warning). Key times are frames at the clip's rate, a rate within
    0.01 % of a whole number taken as that number (as the FBX writer does). Quaternions are x y z w, made continuous from frame to
    frame; polygons are triangulated as fans; texture coordinates are flipped to glTF's top-left
    origin; a vertex keeps its four largest skin weights, normalised.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import whole_frame_rate
from mocap.pipeline.formats import Warn, WriteOptions
from mocap.pipeline.kinematics import bind_matrices
from mocap.pipeline.mesh import SkinnedMesh
from mocap.pipeline.motion import Motion

from ..capsules import capsule_body, rig_radii

__all__ = ["write_glb", "write_gltf"]

_FLOAT, _UINT, _USHORT = 5126, 5125, 5123
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


class _Buffer:
    """The binary buffer with its views and accessors, 4-byte aligned."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add_bytes(self, data: bytes) -> int:
        """A buffer view holding ``data`` as it is (an image file); returns the view's index."""
        self.data.extend(b"\x00" * (-len(self.data) % 4))
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": len(data)})
        self.data.extend(data)
        return len(self.views) - 1

    def add(self, array: np.ndarray, kind: str, component: int, *, target: int | None = None, bounds: bool = False) -> int:
        raw = np.ascontiguousarray(array).tobytes()
        self.data.extend(b"\x00" * (-len(self.data) % 4))
        view: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.data.extend(raw)
        self.views.append(view)
        accessor: dict[str, Any] = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(array.shape[0]), "type": kind}
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            accessor["min"] = [float(v) for v in flat.min(axis=0)]
            accessor["max"] = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def _continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions ``(F, 4)`` with each frame's sign chosen on the side of the previous one."""
    flips = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0.0, -1.0, 1.0)
    return q * np.concatenate(([1.0], np.cumprod(flips)))[:, None]


def _vertices(mesh: SkinnedMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
    """Per-corner data made into glTF vertices: (source vertex, positions, normals, uvs, triangles, material per triangle)."""
    columns = [mesh.corner_vertices[:, None].astype(np.float64)]
    if mesh.normals is not None:
        columns.append(np.round(mesh.normals, 6))
    if mesh.uvs is not None:
        columns.append(np.round(mesh.uvs, 7))
    _, first, corner_to_vertex = np.unique(np.concatenate(columns, axis=1), axis=0, return_index=True, return_inverse=True)
    corner_to_vertex = corner_to_vertex.reshape(-1)
    source = mesh.corner_vertices[first]
    positions = mesh.positions_m[source]
    normals = None if mesh.normals is None else mesh.normals[first] / np.maximum(np.linalg.norm(mesh.normals[first], axis=1, keepdims=True), 1e-12)
    uvs = None if mesh.uvs is None else np.stack((mesh.uvs[first, 0], 1.0 - mesh.uvs[first, 1]), axis=1)
    starts = np.concatenate(([0], np.cumsum(mesh.face_sizes)[:-1]))
    triangles, owners = [], []
    for face, (start, size) in enumerate(zip(starts.tolist(), mesh.face_sizes.tolist())):
        for k in range(1, size - 1):
            triangles.append((start, start + k, start + k + 1))
            owners.append(face)
    tri = corner_to_vertex[np.array(triangles, dtype=np.int64)]
    materials = mesh.polygon_materials()
    face_material = materials[np.array(owners)] if len(materials) else np.zeros(len(tri), dtype=int)
    return source, positions, normals, uvs, tri, face_material


def _document(motion: Motion, warn: Warn, options: WriteOptions) -> tuple[dict[str, Any], bytes]:
    if options.units not in ("source", "m"):
        warn(f"glTF is in meters by definition; stages.export.units = {options.units!r} does not apply")
    if options.up_axis == "z":
        warn("glTF is +Y up by definition; stages.export.up_axis = 'z' does not apply")
    skel = motion.skeleton
    joints = skel.num_joints
    buffer = _Buffer()
    rest_q = np.asarray(skel.rest_rotations_quat_wxyz)
    nodes: list[dict[str, Any]] = []
    for j, name in enumerate(skel.names):
        node: dict[str, Any] = {"name": name}
        translation = np.asarray(motion.root_translation_m[0] if j == 0 else skel.offsets_m[j])
        if np.any(translation != 0):
            node["translation"] = [float(v) for v in translation]
        if np.any(rest_q[j] != (1.0, 0.0, 0.0, 0.0)):
            node["rotation"] = [float(v) for v in rot.wxyz_to_xyzw(rest_q[j])]
        children = [c for c in range(joints) if skel.parents[c] == j]
        if children:
            node["children"] = children
        nodes.append(node)

    mesh = motion.mesh if motion.mesh is not None else capsule_body(skel, rig_radii(skel))
    index_of = {name: i for i, name in enumerate(skel.names)}
    inverse_bind = np.linalg.inv(bind_matrices(skel, mesh))
    inverse_bind[:, 3] = (0.0, 0.0, 0.0, 1.0)
    ibm = buffer.add(np.transpose(inverse_bind, (0, 2, 1)).astype("<f4").reshape(joints, 16), "MAT4", _FLOAT)

    source, positions, normals, uvs, triangles, tri_material = _vertices(mesh)
    joint_index = np.array([index_of[n] for n in mesh.skin_joints], dtype=np.int64)
    skin_joints, skin_weights = mesh.top_influences(joint_index)
    skin_weights[:, 0] += 1.0 - skin_weights.sum(axis=1)  # exact sums in float32, as the validator checks
    skin_joints, skin_weights = skin_joints[source], skin_weights[source]
    attributes = {"POSITION": buffer.add(positions.astype("<f4"), "VEC3", _FLOAT, target=_ARRAY_BUFFER, bounds=True)}
    if normals is not None:
        attributes["NORMAL"] = buffer.add(normals.astype("<f4"), "VEC3", _FLOAT, target=_ARRAY_BUFFER)
    if uvs is not None:
        attributes["TEXCOORD_0"] = buffer.add(uvs.astype("<f4"), "VEC2", _FLOAT, target=_ARRAY_BUFFER)
    attributes["JOINTS_0"] = buffer.add(skin_joints.astype("<u2"), "VEC4", _USHORT, target=_ARRAY_BUFFER)
    attributes["WEIGHTS_0"] = buffer.add(skin_weights.astype("<f4"), "VEC4", _FLOAT, target=_ARRAY_BUFFER)
    materials = list(mesh.materials) or ["default"]
    primitives = []
    for m in range(len(materials)):
        mine = triangles[tri_material == m]
        if len(mine):
            indices = buffer.add(mine.reshape(-1).astype("<u4"), "SCALAR", _UINT, target=_ELEMENT_ARRAY_BUFFER)
            primitives.append({"attributes": attributes, "indices": indices, "material": m, "mode": 4})
    mesh_node = len(nodes)
    nodes.append({"name": mesh.name, "mesh": 0, "skin": 0})

    times = np.arange(motion.num_frames, dtype=np.float64) / float(whole_frame_rate(1 / motion.frame_time_s))
    time_accessor = buffer.add(times.astype("<f4"), "SCALAR", _FLOAT, bounds=True)
    samplers, channels = [], []
    translations = motion.joint_translations_m()
    local = np.asarray(motion.local_rotations_quat_wxyz)
    moving = np.ptp(translations, axis=0).max(axis=1) > 1e-9 if motion.num_frames > 1 else np.zeros(joints, dtype=bool)
    for j in range(joints):
        paths = [("rotation", rot.wxyz_to_xyzw(_continuous(local[:, j])), "VEC4")]
        if j == 0 or moving[j]:
            paths.append(("translation", translations[:, j], "VEC3"))
        for path, values, kind in paths:
            output = buffer.add(values.astype("<f4"), kind, _FLOAT)
            samplers.append({"input": time_accessor, "output": output, "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": j, "path": path}})

    images = [{"bufferView": buffer.add_bytes(data), "mimeType": kind} for data, kind in zip(mesh.images, mesh.image_types)]
    material_entries = []
    for m, name in enumerate(materials):
        pbr: dict[str, Any] = {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}
        image = mesh.material_images[m] if m < len(mesh.material_images) else -1
        if image >= 0:
            pbr["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
            pbr["baseColorTexture"] = {"index": image}
        material_entries.append({"name": name, "pbrMetallicRoughness": pbr})

    document = {
        "asset": {"version": "2.0", "generator": "mocap"},
        "scene": 0,
        "scenes": [{"name": motion.name, "nodes": [0, mesh_node]}],
        "nodes": nodes,
        "skins": [{"name": skel.names[0], "joints": list(range(joints)), "skeleton": 0, "inverseBindMatrices": ibm}],
        "meshes": [{"name": mesh.name, "primitives": primitives}],
        "materials": material_entries,
        "animations": [{"name": motion.name, "samplers": samplers, "channels": channels}],
        "accessors": buffer.accessors,
        "bufferViews": buffer.views,
        "buffers": [{"byteLength": len(buffer.data)}],
    }
    if images:
        document.update(images=images, textures=[{"source": k, "sampler": 0} for k in range(len(images))], samplers=[{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}])
    return document, bytes(buffer.data)


def _json_bytes(document: dict[str, Any]) -> bytes:
    return json.dumps(document, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def write_glb(motion: Motion, path: Path, options: WriteOptions = WriteOptions(), warn: Warn = lambda _: None) -> list[Path]:
    """Write ``motion`` as a binary glTF at ``path``; returns ``[path]``."""
    path = Path(path)
    document, data = _document(motion, warn, options)
    text = _json_bytes(document)
    text += b" " * (-len(text) % 4)
    data += b"\x00" * (-len(data) % 4)
    total = 12 + 8 + len(text) + 8 + len(data)
    path.write_bytes(
        b"glTF" + struct.pack("<II", 2, total)
        + struct.pack("<I", len(text)) + b"JSON" + text
        + struct.pack("<I", len(data)) + b"BIN\x00" + data
    )
    return [path]


def write_gltf(motion: Motion, path: Path, options: WriteOptions = WriteOptions(), warn: Warn = lambda _: None) -> list[Path]:
    """Write ``motion`` as ``path`` (``.gltf``, JSON) and its buffer beside it (``.bin``)."""
    path = Path(path)
    document, data = _document(motion, warn, options)
    binary = path.with_suffix(".bin")
    document["buffers"][0]["uri"] = binary.name
    binary.write_bytes(data)
    path.write_bytes(_json_bytes(document))
    return [path, binary]
