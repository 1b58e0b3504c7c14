"""The skinned mesh of a glTF file, kept so that exporting onto its own skeleton carries it back.

The first node that uses the skin and has a mesh: its triangle primitives (positions, normals,
first texture coordinates, four joint influences), one material per primitive with its base
colour image (from the GLB, a ``data:`` URI, or a file inside the model's own folder; nothing
else is opened). glTF skins a vertex with its joints' global transforms times their inverse bind
matrices and ignores the mesh node's own transform, so the positions as stored are the bind pose
in the scene's world, and a joint's bind pose is the inverse of its inverse bind matrix. Every
value is read through :mod:`.document`, so a malformed one is refused with its place.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mocap.pipeline.mesh import SkinnedMesh

from .document import Doc, Value

__all__ = ["skinned_mesh"]

_TRIANGLES = 4
_INFLUENCES = 4


def _image(doc: Doc, ref: Value) -> tuple[bytes, str]:
    entry = doc.entry("images", ref.index("images"))
    mime = entry["mimeType"].text() if entry.has("mimeType") else ""
    if entry.has("bufferView"):
        return doc.view_bytes(entry["bufferView"].index("bufferViews")), mime or "image/png"
    uri = entry["uri"]
    data = doc._uri(uri)
    text = uri.text()
    if text.startswith("data:"):
        return data, text[5:].split(",")[0].split(";")[0] or "image/png"
    return data, "image/jpeg" if text.lower().endswith((".jpg", ".jpeg")) else "image/png"


def _attribute(doc: Doc, attributes: Value, name: str, count: int, width: int, default: np.ndarray) -> np.ndarray | None:
    if not attributes.has(name):
        return None
    values = doc.accessor(attributes[name])
    if values.shape != (count, width):
        raise attributes[name].error(f"{name} holds {values.shape[0]} items of {values.shape[1]}, expected {count} of {width}")
    return values


def skinned_mesh(doc: Doc, joint_names: dict[int, str]) -> SkinnedMesh | None:
    """The mesh skinned with ``skins[0]``, or ``None``; ``joint_names`` maps joint nodes to names."""
    found = next((n for n in doc.table("nodes") if n.has("mesh") and n.has("skin") and n["skin"].raw == 0), None)
    if found is None:
        return None
    skin = doc.entry("skins", 0)
    skin_nodes = [j.index("nodes") for j in skin["joints"].items()]
    if skin.has("inverseBindMatrices"):
        inverse_bind = doc.accessor(skin["inverseBindMatrices"])
        if inverse_bind.shape != (len(skin_nodes), 16):
            raise skin["inverseBindMatrices"].error(f"expected {len(skin_nodes)} 4x4 matrices, one per joint, got {inverse_bind.shape[0]} of {inverse_bind.shape[1]}")
        inverse_bind = inverse_bind.reshape(-1, 4, 4).transpose(0, 2, 1)
    else:
        inverse_bind = np.tile(np.eye(4), (len(skin_nodes), 1, 1))
    mesh_ref = found["mesh"]
    mesh = doc.entry("meshes", mesh_ref.index("meshes"))
    positions: list[Any] = []
    normals: list[Any] = []
    uvs: list[Any] = []
    joints: list[Any] = []
    weights: list[Any] = []
    corners: list[Any] = []
    face_material: list[Any] = []
    materials: list[int] = []
    has_normals = has_uvs = True
    primitives = mesh.get("primitives")
    for primitive in [] if primitives is None else primitives.items():
        mode = primitive["mode"].integer() if primitive.has("mode") else _TRIANGLES
        attributes = primitive.get("attributes")
        if mode != _TRIANGLES or attributes is None or not attributes.has("POSITION"):
            continue
        p = doc.accessor(attributes["POSITION"])
        if p.shape[1] != 3:
            raise attributes["POSITION"].error(f"expected positions of 3 numbers, got {p.shape[1]}")
        count = len(p)
        offset = sum(len(x) for x in positions)
        positions.append(p)
        normal = _attribute(doc, attributes, "NORMAL", count, 3, np.zeros((count, 3)))
        uv = _attribute(doc, attributes, "TEXCOORD_0", count, 2, np.zeros((count, 2)))
        joint = _attribute(doc, attributes, "JOINTS_0", count, _INFLUENCES, np.zeros((count, 4)))
        weight = _attribute(doc, attributes, "WEIGHTS_0", count, _INFLUENCES, np.zeros((count, 4)))
        has_normals &= normal is not None
        has_uvs &= uv is not None
        normals.append(np.zeros((count, 3)) if normal is None else normal)
        uvs.append(np.zeros((count, 2)) if uv is None else uv)
        joints.append(np.zeros((count, 4), dtype=np.int64) if joint is None else joint.astype(np.int64))
        weights.append(np.tile([1.0, 0, 0, 0], (count, 1)) if weight is None else weight)
        if primitive.has("indices"):
            index = doc.accessor(primitive["indices"])[:, 0].astype(np.int64)
            if index.size and (index.min() < 0 or index.max() >= count):
                raise primitive["indices"].error(f"an index points past the primitive's {count} vertices")
        else:
            index = np.arange(count)
        if len(index) % 3:
            raise primitive.error(f"{len(index)} corners do not make whole triangles")
        corners.append(index + offset)
        material = primitive["material"].index("materials") if primitive.has("material") else -1
        if material not in materials:
            materials.append(material)
        face_material.append(np.full(len(index) // 3, materials.index(material)))
    if not positions:
        return None
    position = np.concatenate(positions)
    corner = np.concatenate(corners)
    influence_joint, influence_weight = np.concatenate(joints), np.concatenate(weights)
    if influence_joint.size and (influence_joint.max() >= len(skin_nodes) or influence_joint.min() < 0):
        raise mesh.error(f"JOINTS_0 names joint {int(influence_joint.max())} of a {len(skin_nodes)}-joint skin")
    vertex = np.repeat(np.arange(len(position)), 4)
    slot, value = influence_joint.reshape(-1), influence_weight.reshape(-1)
    keep = value > 0
    used = sorted(set(slot[keep].tolist()))
    unknown = [skin_nodes[s] for s in used if skin_nodes[s] not in joint_names]
    if unknown:
        raise skin["joints"].error(f"nodes {unknown[:5]} weigh vertices but are not joints of the skeleton")
    skin_joints = [joint_names[skin_nodes[s]] for s in used]
    renumber = {s: i for i, s in enumerate(used)}
    try:
        bind = np.linalg.inv(inverse_bind[used])
    except np.linalg.LinAlgError:
        raise skin["inverseBindMatrices"].error("holds a matrix that cannot be inverted") from None
    lengths = np.linalg.norm(bind[:, :3, :3], axis=1, keepdims=True)
    if not np.all(lengths > 1e-12) or not np.all(np.isfinite(bind)):
        raise skin.error("inverseBindMatrices: a joint's bind matrix has no size")
    bind[:, :3, :3] /= lengths  # joints are rigid
    gltf_materials = doc.table("materials")
    images: list[bytes] = []
    image_types: list[str] = []
    material_images: list[int] = []
    names: list[str] = []
    for m in materials:
        entry = gltf_materials[m] if m >= 0 else None
        name = entry.get("name") if entry is not None else None
        names.append(name.raw if name is not None and isinstance(name.raw, str) and name.raw else (f"material{m}" if m >= 0 else "default"))
        pbr = entry.get("pbrMetallicRoughness") if entry is not None else None
        texture = pbr.get("baseColorTexture") if pbr is not None else None
        if texture is None:
            material_images.append(-1)
            continue
        source = doc.entry("textures", texture["index"].index("textures")).get("source")
        if source is None:
            material_images.append(-1)
            continue
        data, kind = _image(doc, source)
        images.append(data)
        image_types.append(kind)
        material_images.append(len(images) - 1)
    uv = np.concatenate(uvs)
    name = found.get("name") or mesh.get("name")
    return SkinnedMesh(
        name=name.raw if name is not None and isinstance(name.raw, str) and name.raw else "mesh",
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
