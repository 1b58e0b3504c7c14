"""The skinned mesh of a glTF file, kept so that exporting onto its own skeleton carries it back.

The first node that uses the skin and has a mesh: its triangle primitives (positions, normals,
first texture coordinates, four joint influences), one material per primitive with its base
colour image (from the GLB, a ``data:`` URI, or a file inside the model's own folder; nothing
else is opened). glTF skins a vertex with its joints' global transforms times their inverse bind
matrices and ignores the mesh node's own transform, so the positions as stored are the bind pose
in the scene's world, and a joint's bind pose is the inverse of its inverse bind matrix.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np

from mocap.pipeline.errors import InputError
from mocap.pipeline.mesh import SkinnedMesh

__all__ = ["skinned_mesh"]

_TRIANGLES = 4


def _image(gl: Any, index: int) -> tuple[bytes, str]:
    entry = gl.array("images")[index]
    where = f"images[{index}]"
    if "bufferView" in entry:
        view = gl.array("bufferViews")[int(entry["bufferView"])]
        blob = gl.buffer(int(view["buffer"]))
        start = int(view.get("byteOffset", 0))
        return blob[start : start + int(view["byteLength"])], str(entry.get("mimeType", "image/png"))
    uri = str(entry.get("uri", ""))
    if uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        try:
            return base64.b64decode(payload), head[5:].split(";")[0] or "image/png"
        except ValueError:
            raise InputError(gl.path, f"{where}: a data: URI that is not base64") from None
    folder = gl.path.parent.resolve()
    target = (folder / uri).resolve()
    if folder not in target.parents:
        raise InputError(gl.path, f"{where} points outside its folder ({uri!r}); refused")
    try:
        data = target.read_bytes()
    except OSError as exc:
        raise InputError(gl.path, f"{where}: cannot read {uri!r}: {exc.strerror or exc}") from None
    return data, "image/jpeg" if target.suffix.lower() in (".jpg", ".jpeg") else "image/png"


def skinned_mesh(gl: Any, joint_names: dict[int, str]) -> SkinnedMesh | None:
    """The mesh skinned with ``skins[0]``, or ``None``; ``joint_names`` maps joint nodes to names."""
    nodes = gl.array("nodes")
    found = next((n for n in nodes if n.get("skin") == 0 and "mesh" in n), None)
    if found is None:
        return None
    skin = gl.array("skins")[0]
    skin_nodes = [int(j) for j in skin["joints"]]
    inverse_bind = gl.accessor(int(skin["inverseBindMatrices"])).reshape(-1, 4, 4).transpose(0, 2, 1) if "inverseBindMatrices" in skin else np.tile(np.eye(4), (len(skin_nodes), 1, 1))
    mesh = gl.array("meshes")[int(found["mesh"])]
    positions, normals, uvs, joints, weights, corners, face_material = [], [], [], [], [], [], []
    materials: list[int] = []
    has_normals = has_uvs = True
    for primitive in mesh.get("primitives", []):
        if primitive.get("mode", _TRIANGLES) != _TRIANGLES or "POSITION" not in primitive.get("attributes", {}):
            continue
        attributes = primitive["attributes"]
        p = gl.accessor(int(attributes["POSITION"]))
        count = len(p)
        offset = sum(len(x) for x in positions)
        positions.append(p)
        has_normals &= "NORMAL" in attributes
        has_uvs &= "TEXCOORD_0" in attributes
        normals.append(gl.accessor(int(attributes["NORMAL"])) if "NORMAL" in attributes else np.zeros((count, 3)))
        uvs.append(gl.accessor(int(attributes["TEXCOORD_0"])) if "TEXCOORD_0" in attributes else np.zeros((count, 2)))
        joints.append(gl.accessor(int(attributes["JOINTS_0"])).astype(np.int64) if "JOINTS_0" in attributes else np.zeros((count, 4), dtype=np.int64))
        weights.append(gl.accessor(int(attributes["WEIGHTS_0"])) if "WEIGHTS_0" in attributes else np.tile([1.0, 0, 0, 0], (count, 1)))
        index = gl.accessor(int(primitive["indices"]))[:, 0].astype(np.int64) if "indices" in primitive else np.arange(count)
        if index.size and (index.min() < 0 or index.max() >= count):
            raise InputError(gl.path, f"meshes[{found['mesh']}]: an index points past the primitive's {count} vertices")
        corners.append(index + offset)
        material = int(primitive.get("material", -1))
        if material not in materials:
            materials.append(material)
        face_material.append(np.full(len(index) // 3, materials.index(material)))
    if not positions:
        return None
    position = np.concatenate(positions)
    corner = np.concatenate(corners)
    influence_joint, influence_weight = np.concatenate(joints), np.concatenate(weights)
    if influence_joint.size and influence_joint.max() >= len(skin_nodes):
        raise InputError(gl.path, f"meshes[{found['mesh']}]: JOINTS_0 names joint {int(influence_joint.max())} of a {len(skin_nodes)}-joint skin")
    vertex = np.repeat(np.arange(len(position)), 4)
    slot, value = influence_joint.reshape(-1), influence_weight.reshape(-1)
    keep = value > 0
    used = sorted(set(slot[keep].tolist()))
    skin_joints = [joint_names[skin_nodes[s]] for s in used]
    renumber = {s: i for i, s in enumerate(used)}
    bind = np.linalg.inv(inverse_bind[used])
    bind[:, :3, :3] /= np.linalg.norm(bind[:, :3, :3], axis=1, keepdims=True)  # joints are rigid
    gltf_materials = gl.array("materials")
    images: list[bytes] = []
    image_types: list[str] = []
    material_images: list[int] = []
    names: list[str] = []
    for m in materials:
        entry = gltf_materials[m] if 0 <= m < len(gltf_materials) else {}
        names.append(str(entry.get("name") or (f"material{m}" if m >= 0 else "default")))
        texture = entry.get("pbrMetallicRoughness", {}).get("baseColorTexture")
        if texture is None:
            material_images.append(-1)
            continue
        source = gl.array("textures")[int(texture["index"])].get("source")
        if source is None:
            material_images.append(-1)
            continue
        data, kind = _image(gl, int(source))
        images.append(data)
        image_types.append(kind)
        material_images.append(len(images) - 1)
    uv = np.concatenate(uvs)
    return SkinnedMesh(
        name=str(found.get("name") or mesh.get("name") or "mesh"),
        positions_m=position,
        face_sizes=np.full(len(corner) // 3, 3),
        corner_vertices=corner,
        normals=np.concatenate(normals)[corner] if has_normals else None,
        uvs=np.stack((uv[:, 0], 1.0 - uv[:, 1]), axis=1)[corner] if has_uvs else None,
        materials=tuple(names),
        face_materials=np.concatenate(face_material),
        skin_joints=tuple(skin_joints),
        bind_world=bind,
        weight_joint=np.array([renumber[s] for s in slot[keep].tolist()], dtype=np.int64),
        weight_vertex=vertex[keep],
        weight_value=value[keep],
        images=tuple(images),
        image_types=tuple(image_types),
        material_images=tuple(material_images),
    )
