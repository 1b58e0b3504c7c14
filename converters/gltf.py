"""glTF 2.0 reader (``.gltf`` with its buffers, and binary ``.glb``): the skin's skeleton, every
animation as a clip.

What is read
    The first skin's joints, and the nodes between them (a joint's parent is its nearest joint
    ancestor); a file without a skin, the nodes its animations move and those between them; the root joint's ancestors (CesiumMan's Z-up-to-Y-up matrix) move the root.
    Joints without a name are called ``joint<node index>``. Each animation is a clip
    (``<file>@<animation>`` when there are several), sampled at ``stages.import.fps`` or, by
    default, at the rate of its keys but at least 24 fps (RiggedFigure has two keys per channel);
    LINEAR, STEP and CUBICSPLINE samplers. The skinned mesh, its materials and their base colour
    images are kept (:mod:`.gltf_mesh`). glTF is meters and
    +Y up by definition; a skeleton whose height says otherwise (the Fox, about 79 units tall) is
    read in the unit that makes it plausible, with a warning.

Safety: buffers are read only from the GLB itself, from ``data:`` URIs, or from files inside the
glTF file's own folder; nothing else a file points at is opened.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import InputError
from mocap.pipeline.formats import Format, ReadOptions, Warn
from mocap.pipeline.motion import Motion

from .gltf_mesh import skinned_mesh
from .world_pose import SampledScene, motions_from_world

__all__ = ["GLTF", "read_gltf"]

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALISE = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}


class _File:
    """The JSON document and its buffers, with typed access to accessors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
        glb_bin = None
        if data[:4] == b"glTF":
            if len(data) < 20:
                raise InputError(path, "truncated GLB: shorter than its 20-byte header")
            version, length = struct.unpack_from("<II", data, 4)
            if version != 2:
                raise InputError(path, f"GLB version {version}; mocap reads glTF 2.0")
            if length > len(data):
                raise InputError(path, f"truncated GLB: the header says {length} bytes, the file has {len(data)}")
            offset, chunks = 12, {}
            while offset + 8 <= length:
                size, kind = struct.unpack_from("<I4s", data, offset)
                if offset + 8 + size > length:
                    raise InputError(path, f"truncated GLB: a {kind!r} chunk runs past the end of the file")
                chunks.setdefault(kind, data[offset + 8 : offset + 8 + size])
                offset += 8 + size + (-size % 4)
            if b"JSON" not in chunks:
                raise InputError(path, "GLB without a JSON chunk")
            text, glb_bin = chunks[b"JSON"], chunks.get(b"BIN\x00")
        else:
            text = data
        try:
            self.doc: dict[str, Any] = json.loads(text.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(path, f"not a glTF file: its JSON does not parse ({exc})") from None
        if not isinstance(self.doc, dict) or str(self.doc.get("asset", {}).get("version", "")).split(".")[0] != "2":
            raise InputError(path, "not a glTF 2.0 file (asset.version is not 2.x)")
        self._glb_bin = glb_bin
        self._buffers: dict[int, bytes] = {}

    def buffer(self, index: int) -> bytes:
        if index not in self._buffers:
            entry = self.array("buffers")[index]
            uri = entry.get("uri")
            if uri is None:
                if self._glb_bin is None:
                    raise InputError(self.path, f"buffers[{index}] has no uri and the file has no GLB binary chunk")
                blob = self._glb_bin
            elif uri.startswith("data:"):
                try:
                    blob = base64.b64decode(uri.split(",", 1)[1])
                except (IndexError, ValueError):
                    raise InputError(self.path, f"buffers[{index}]: a data: URI that is not base64") from None
            else:
                folder = self.path.parent.resolve()
                target = (folder / uri).resolve()
                if folder not in target.parents:  # nothing outside the file's own folder is read
                    raise InputError(self.path, f"buffers[{index}] points outside its folder ({uri!r}); refused")
                try:
                    blob = target.read_bytes()
                except OSError as exc:
                    raise InputError(self.path, f"buffers[{index}]: cannot read {uri!r}: {exc.strerror or exc}") from None
            if len(blob) < int(entry.get("byteLength", 0)):
                raise InputError(self.path, f"buffers[{index}] holds {len(blob)} bytes, declares {entry.get('byteLength')}")
            self._buffers[index] = blob
        return self._buffers[index]

    def array(self, key: str) -> list[Any]:
        """The document's top-level list ``key`` (``nodes``, ``skins``...), empty when absent."""
        value = self.doc.get(key, [])
        if not isinstance(value, list):
            raise InputError(self.path, f"{key}: expected a list")
        return value

    def accessor(self, index: int) -> np.ndarray:
        """Accessor ``index`` as float64 ``(count, width)``."""
        where = f"accessors[{index}]"
        try:
            acc = self.array("accessors")[index]
            kind = _COMPONENTS[acc["componentType"]]
            width = _WIDTH[acc["type"]]
            count = int(acc["count"])
            view = self.array("bufferViews")[acc["bufferView"]]
        except (IndexError, KeyError, TypeError) as exc:
            raise InputError(self.path, f"{where}: malformed ({exc})") from None
        item = np.dtype(kind).itemsize * width
        stride = int(view.get("byteStride", 0)) or item
        start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
        blob = self.buffer(int(view["buffer"]))
        end = start + stride * (count - 1) + item if count else start
        if end > len(blob) or end > int(view.get("byteOffset", 0)) + int(view["byteLength"]) + (0 if stride == item else stride):
            raise InputError(self.path, f"{where}: {count} items run past the end of its buffer view")
        raw = np.ndarray((count, width), dtype=kind, buffer=blob, offset=start, strides=(stride, np.dtype(kind).itemsize))
        values = raw.astype(np.float64)
        if acc.get("normalized") and kind in _NORMALISE:
            values = np.maximum(values / _NORMALISE[kind], -1.0)
        if not np.all(np.isfinite(values)):
            raise InputError(self.path, f"{where}: holds NaN or infinite values")
        return values


def _local_matrix(node: dict[str, Any]) -> np.ndarray:
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    out = np.eye(4)
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    out[:3, :3] = rot.to_matrix(rot.normalize(np.array([w, x, y, z]))) * np.array(node.get("scale", [1.0, 1.0, 1.0]))
    out[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return out


def _sample(times: np.ndarray, keys: np.ndarray, values: np.ndarray, mode: str, is_rotation: bool) -> np.ndarray:
    """A sampler's values at ``times`` ``(F,)``; cubic splines use their key values (not tangents)."""
    if mode == "CUBICSPLINE":
        values = values.reshape(len(keys), 3, -1)[:, 1]
    if len(keys) == 1:
        return np.repeat(values[:1], len(times), axis=0)
    i = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, len(keys) - 2)
    if mode == "STEP":
        return values[np.where(times >= keys[-1], len(keys) - 1, i)]
    u = np.clip((times - keys[i]) / np.maximum(keys[i + 1] - keys[i], 1e-12), 0.0, 1.0)[:, None]
    a, b = values[i], values[i + 1]
    if is_rotation:  # normalised lerp on the shorter arc
        b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
        out = a * (1 - u) + b * u
        return out / np.linalg.norm(out, axis=-1, keepdims=True)
    return a * (1 - u) + b * u


def _animated_hierarchy(gl: _File, parent_of: dict[int, int]) -> list[int]:
    """The nodes animation channels move, with every node between them and their common ancestor,
    in file order; empty when nothing is animated."""
    targets = {int(c["target"]["node"]) for a in gl.array("animations") for c in a.get("channels", []) if "node" in c.get("target", {})}
    if not targets:
        return []
    chains = []
    for node in targets:
        chain, up = [node], parent_of.get(node)
        while up is not None:
            chain.append(up)
            up = parent_of.get(up)
        chains.append(chain[::-1])  # root first
    common = 0
    while all(len(c) > common for c in chains) and len({c[common] for c in chains}) == 1:
        common += 1
    top = max(common - 1, 0)  # the deepest node every chain passes through
    keep = {n for c in chains for n in c[top:]}
    return sorted(keep)


def read_gltf(path: Path, options: ReadOptions = ReadOptions(), warn: Warn = lambda _: None) -> list[Motion]:
    """Read a glTF 2.0 file into one clip per animation, in meters, +Y up."""
    path = Path(path)
    gl = _File(path)
    nodes = gl.array("nodes")
    skins = gl.array("skins")
    parent_of = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    if skins and skins[0].get("joints"):
        joint_nodes = [int(j) for j in skins[0]["joints"]]
    else:  # no skin: the animated nodes and the nodes between them make the skeleton
        joint_nodes = _animated_hierarchy(gl, parent_of)
        if not joint_nodes:
            raise InputError(path, "has no skin and no animated nodes; mocap reads skeletal animation")
    joint_set = set(joint_nodes)

    def joint_parent(n: int) -> int | None:
        up = parent_of.get(n)
        while up is not None and up not in joint_set:
            up = parent_of.get(up)
        return up

    roots = [j for j in joint_nodes if joint_parent(j) is None]
    if len(roots) != 1:
        raise InputError(path, f"skins[0] has {len(roots)} root joints; expected one skeleton tree")
    order: list[int] = []
    kids: dict[int, list[int]] = {}
    for j in joint_nodes:
        p = joint_parent(j)
        if p is not None:
            kids.setdefault(p, []).append(j)
    stack = [roots[0]]
    while stack:
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(kids.get(n, [])))
    index = {n: i for i, n in enumerate(order)}
    parents = [-1 if joint_parent(n) is None else index[joint_parent(n)] for n in order]  # type: ignore[index]
    # Every node from a scene root down to each joint is evaluated (nodes between joints included).
    chain: list[int] = []
    for n in order:
        path_up = []
        up: int | None = n
        while up is not None and up not in chain:
            path_up.append(up)
            up = parent_of.get(up)
        chain.extend(reversed(path_up))
    chain_index = {n: i for i, n in enumerate(chain)}
    static = np.array([_local_matrix(nodes[n]) for n in chain])

    def world_of(local: np.ndarray) -> np.ndarray:
        world = np.empty_like(local)
        for i, n in enumerate(chain):
            up = parent_of.get(n)
            world[..., i, :, :] = local[..., i, :, :] if up is None else world[..., chain_index[up], :, :] @ local[..., i, :, :]
        return world

    rest = world_of(static)
    takes = []
    rate = float(options.fps or 0.0)
    for a, anim in enumerate(gl.array("animations")):
        samplers = anim.get("samplers", [])
        channels = [c for c in anim.get("channels", []) if c.get("target", {}).get("node") in chain_index]
        inputs = [gl.accessor(int(samplers[c["sampler"]]["input"]))[:, 0] for c in channels]
        if not inputs:
            continue
        begin = min(float(k[0]) for k in inputs)
        end = max(float(k[-1]) for k in inputs)
        if rate <= 0:  # the keys' own rate (the median spacing of the densest channel), at least 24 fps
            spacing = min(float(np.median(np.diff(k))) for k in inputs if len(k) > 1) if any(len(k) > 1 for k in inputs) else 1.0 / 30.0
            fps = float(np.clip(round(1.0 / spacing), 24, 240))
        else:
            fps = rate
        frames = max(1, int(round((end - begin) * fps)) + 1)
        times = begin + np.arange(frames) / fps
        trs = {n: {"translation": np.tile(nodes[n].get("translation", [0.0, 0.0, 0.0]), (frames, 1)),
                   "rotation": np.tile(nodes[n].get("rotation", [0.0, 0.0, 0.0, 1.0]), (frames, 1)),
                   "scale": np.tile(nodes[n].get("scale", [1.0, 1.0, 1.0]), (frames, 1))} for n in chain if "matrix" not in nodes[n]}
        for channel, keys in zip(channels, inputs):
            node, prop = channel["target"]["node"], channel["target"].get("path")
            if prop not in ("translation", "rotation", "scale") or node not in trs:
                continue
            sampler = samplers[channel["sampler"]]
            values = gl.accessor(int(sampler["output"]))
            trs[node][prop] = _sample(times, keys, values, sampler.get("interpolation", "LINEAR"), prop == "rotation")
        local = np.repeat(static[None], frames, axis=0)
        for n, parts in trs.items():
            x, y, z, w = parts["rotation"].T
            m = rot.to_matrix(rot.normalize(np.stack((w, x, y, z), axis=-1))) * parts["scale"][:, None, :]
            local[:, chain_index[n], :3, :3] = m
            local[:, chain_index[n], :3, 3] = parts["translation"]
        takes.append((str(anim.get("name") or f"animation{a}"), world_of(local), fps))
    if not takes:
        raise InputError(path, "has a skeleton but no animation of it; nothing to read as motion")
    fps = takes[0][2]
    names = [str(nodes[n].get("name") or f"joint{n}") for n in order]
    data = SampledScene(
        names=names,
        parents=parents,
        site_parents=[],
        joint_slice=np.array([chain_index[n] for n in order]),  # type: ignore[arg-type]
        site_slice=slice(0, 0),
        rest=rest,
        takes=[(name, world) for name, world, _ in takes],
        fps=fps,
        declared_unit_m=1.0,
        up="y",
    )
    motions = motions_from_world(path, data, "gltf", options, warn)
    if options.mesh:
        mesh = skinned_mesh(gl, {n: motions[0].skeleton.names[i] for i, n in enumerate(order)})
        if mesh is not None:
            factor = motions[0].source.meters_per_unit
            mesh = mesh if factor == 1.0 else mesh.scaled(factor)
            motions = [m.replace(mesh=mesh) for m in motions]
    return motions


GLTF = Format(
    name="gltf",
    extensions=(".glb", ".gltf"),
    description="glTF 2.0, .glb and .gltf with its buffers (read)",
    read=read_gltf,
)
