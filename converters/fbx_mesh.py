"""The skinned mesh of an FBX file, read with ufbx in a child process.

Why a child process
    The skin's clusters name their bones only through objects of the ufbx 0.0.5 Python bindings
    (``Cluster.bone_node``, ``Element.connections_dst``) whose wrappers crash the interpreter when
    the garbage collector frees them (about one run in three on the Kenney file; the C library
    itself is fine). So the mesh is read by ``python -m mocap.converters.fbx_mesh FILE OUT`` which
    writes plain arrays to ``OUT`` (``.npz``, no pickle) and leaves with ``os._exit`` before any
    wrapper is freed. If the child fails anyway, the parent reads the file without its mesh and
    says so: the skeleton and the motion do not depend on it.

What is read
    The first mesh (of ``scene.meshes``) with a skin and an instance: its vertices in world space at bind time (meters, +Y up, as ufbx
    converts the scene), polygons as they are, per-corner normals and UVs, material names per
    polygon, and per cluster its bone's name, vertex indices, weights and the bone's world matrix
    at bind time (the mesh's geometry-to-world times the inverse of the cluster's geometry-to-bone).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline.formats import Warn
from mocap.pipeline.mesh import SkinnedMesh

__all__ = ["read_skinned_mesh"]

_TIMEOUT_S = 300
_KEEP: list[Any] = []  # (in the child) ufbx wrappers, never freed


def read_skinned_mesh(path: Path, joint_names: tuple[str, ...], warn: Warn) -> SkinnedMesh | None:
    """The first skinned mesh of ``path`` bound to ``joint_names``, or ``None`` when there is none."""
    with tempfile.TemporaryDirectory(prefix="mocap-fbx-mesh-") as folder:
        out = Path(folder) / "mesh.npz"
        try:
            done = subprocess.run(
                [sys.executable, "-m", "mocap.converters.fbx_mesh", str(path), str(out)],
                capture_output=True,
                text=True,
                timeout=_TIMEOUT_S,
            )
        except subprocess.TimeoutExpired:
            warn(f"{path.name}: reading its mesh took over {_TIMEOUT_S} s; read without the mesh")
            return None
        if done.returncode != 0 or not out.exists():
            reason = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
            warn(f"{path.name}: its skinned mesh could not be read ({reason}); read without the mesh")
            return None
        with np.load(out, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    if not arrays.get("found", np.zeros(1))[0]:
        return None
    return _mesh(path, arrays, joint_names, warn)


def _mesh(path: Path, a: dict[str, np.ndarray], joint_names: tuple[str, ...], warn: Warn) -> SkinnedMesh | None:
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


def _extract(path: str) -> dict[str, np.ndarray]:
    import ufbx

    scene = ufbx.load_file(path, target_axes=ufbx.axes_right_handed_y_up, target_unit_meters=1.0, load_external_files=False, ignore_embedded=True)
    keep = _KEEP  # every wrapper stays referenced until os._exit: freeing one can crash
    keep.append(scene)
    meshes = [m for m in scene.meshes if len(m.skin_deformers) and len(m.instances)]
    keep.append(meshes)
    if not meshes:
        return {"found": np.zeros(1)}
    mesh = meshes[0]
    node = mesh.instances[0]
    keep.append(node)
    faces = list(mesh.faces)
    keep.append(faces)
    out = {
        "found": np.ones(1),
        "name": np.array([str(node.name)]),
        "geometry_to_world": ufbx_matrix(node.geometry_to_world),
        "vertices": _flat(mesh.vertices, 3),
        "face_sizes": np.array([f.num_indices for f in faces], dtype=np.int64),
        "corner_vertices": _ints(mesh.vertex_indices),
        "normals": _flat(mesh.vertex_normal.values, 3) if mesh.vertex_normal.exists else np.zeros((0, 3)),
        "normal_index": _ints(mesh.vertex_normal.indices) if mesh.vertex_normal.exists else np.zeros(0, dtype=np.int64),
        "uvs": _flat(mesh.vertex_uv.values, 2) if mesh.vertex_uv.exists else np.zeros((0, 2)),
        "uv_index": _ints(mesh.vertex_uv.indices) if mesh.vertex_uv.exists else np.zeros(0, dtype=np.int64),
        "materials": np.array([str(m.name) for m in mesh.materials] or [""])[: len(mesh.materials)],
        "face_materials": _ints(mesh.face_material) if len(mesh.materials) else np.zeros(0, dtype=np.int64),
    }
    starts = [f.index_begin for f in faces]
    if starts != list(np.concatenate(([0], np.cumsum(out["face_sizes"])[:-1]))):
        raise SystemExit("the mesh's polygons do not follow one another in its index list")
    bones, counts, vertices, weights, to_bone = [], [], [], [], []
    clusters = list(mesh.skin_deformers[0].clusters)
    keep.append(clusters)
    for cluster in clusters:
        connections = list(cluster.connections_dst)
        links = [c.src for c in connections]
        keep.append((cluster, connections, links))
        bone = next((str(e.name) for e in links if e.type == ufbx.ElementType.NODE), "")
        bones.append(bone)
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


def main(argv: list[str]) -> None:
    source, target = argv
    arrays = _extract(source)
    with open(target, "wb") as handle:
        np.savez(handle, **arrays)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # before any ufbx wrapper is freed (see the module docstring)


if __name__ == "__main__":
    main(sys.argv[1:])
