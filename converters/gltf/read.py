"""glTF 2.0 reader (``.gltf`` with its buffers, and binary ``.glb``): the skin's skeleton, every
animation as a clip.

What is read
    The first skin's joints, and the nodes between them (a joint's parent is its nearest joint
    ancestor); a file without a skin, the nodes its animations move and those between them; the root joint's ancestors (CesiumMan's Z-up-to-Y-up matrix) move the root.
    Joints without a name are called ``joint<node index>``. Each animation is a clip
    (``<file>@<animation>`` when there are several), sampled at ``stages.import.fps`` or, by
    default, at the rate of its keys but at least 24 fps (RiggedFigure has two keys per channel);
    LINEAR, STEP and CUBICSPLINE samplers. The skinned mesh, its materials and their base colour
    images are kept (:mod:`.mesh`). glTF is meters and
    +Y up by definition; a skeleton whose height says otherwise (the Fox, about 79 units tall) is
    read in the unit that makes it plausible, with a warning.

Safety: buffers are read only from the GLB itself, from ``data:`` URIs, or from files inside the
glTF file's own folder; nothing else a file points at is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import InputError
from mocap.pipeline.formats import ReadOptions, Warn
from mocap.pipeline.motion import MAX_FRAMES, Motion

from ..world_pose import SampledScene, motions_from_world
from .document import Doc, Value
from .mesh import skinned_mesh

__all__ = ["read_gltf"]

_SAMPLED_PATHS = ("translation", "rotation", "scale")


def _local_matrix(node: Value) -> np.ndarray:
    if node.has("matrix"):
        return node["matrix"].numbers(16).reshape(4, 4).T  # column-major
    out = np.eye(4)
    x, y, z, w = node["rotation"].numbers(4) if node.has("rotation") else (0.0, 0.0, 0.0, 1.0)
    if not w * w + x * x + y * y + z * z > 1e-12:
        raise node["rotation"].error("expected a unit quaternion, got a zero one")
    scale = node["scale"].numbers(3) if node.has("scale") else np.ones(3)
    out[:3, :3] = rot.to_matrix(rot.normalize(np.array([w, x, y, z]))) * scale
    out[:3, 3] = node["translation"].numbers(3) if node.has("translation") else 0.0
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
        return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
    return a * (1 - u) + b * u


def _parents(doc: Doc) -> dict[int, int]:
    """Each node's parent: a node listed as the child of two nodes, or that is its own ancestor, is
    an error (a glTF scene is a forest)."""
    parent_of: dict[int, int] = {}
    for i, node in enumerate(doc.table("nodes")):
        children = node.get("children")
        for child in [] if children is None else children.items():
            c = child.index("nodes")
            if c in parent_of or c == i:
                raise child.error(f"node {c} has two parents" if c in parent_of else f"node {c} is its own child")
            parent_of[c] = i
    for start in parent_of:
        seen, up = {start}, parent_of.get(start)
        while up is not None:
            if up in seen:
                raise InputError(doc.path, f"nodes[{start}] is its own ancestor (the children lists form a cycle)")
            seen.add(up)
            up = parent_of.get(up)
    return parent_of


def _channels(anim: Value) -> list[tuple[Value, int, str]]:
    """An animation's channels with their target node and path."""
    channels = anim.get("channels")
    out = []
    for channel in [] if channels is None else channels.items():
        target = channel["target"]
        if not target.has("node"):
            continue  # an extension's target (KHR_animation_pointer): nothing of the skeleton
        out.append((channel, target["node"].index("nodes"), target["path"].text()))
    return out


def _animated_hierarchy(doc: Doc, parent_of: dict[int, int]) -> list[int]:
    """The nodes animation channels move, with every node between them and their common ancestor,
    in file order; empty when nothing is animated."""
    targets = {node for anim in doc.table("animations") for _, node, _ in _channels(anim)}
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


def _frames(anim: Value, begin: float, end: float, fps: float) -> int:
    frames = (end - begin) * fps
    if not frames < MAX_FRAMES:
        raise anim.error(f"its keys run from {begin:g} to {end:g} s: {frames:.3g} frames at {fps:g} fps, over the {MAX_FRAMES} mocap reads")
    return max(1, int(round(frames)) + 1)


def read_gltf(path: Path, options: ReadOptions = ReadOptions(), warn: Warn = lambda _: None) -> list[Motion]:
    """Read a glTF 2.0 file into one clip per animation, in meters, +Y up."""
    path = Path(path)
    doc = Doc(path)
    with np.errstate(all="ignore"):  # absurd values make inf or NaN, refused once sampled, without a warning per operation
        return _read(doc, options, warn)


def _read(doc: Doc, options: ReadOptions, warn: Warn) -> list[Motion]:
    path = doc.path
    nodes = doc.table("nodes")
    skins = doc.table("skins")
    parent_of = _parents(doc)
    joints_value = skins[0].get("joints") if skins else None
    if joints_value is not None and joints_value.items():
        joint_nodes = [j.index("nodes") for j in joints_value.items()]
        if len(set(joint_nodes)) != len(joint_nodes):
            raise joints_value.error("lists a node twice")
    else:  # no skin: the animated nodes and the nodes between them make the skeleton
        joint_nodes = _animated_hierarchy(doc, parent_of)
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
    for a, anim in enumerate(doc.table("animations")):
        samplers = anim.get("samplers")
        sampler_list = [] if samplers is None else samplers.items()
        channels = []
        for channel, node, prop in _channels(anim):
            if node not in chain_index or prop not in _SAMPLED_PATHS or nodes[node].has("matrix"):
                continue
            s = channel["sampler"].integer()
            if s >= len(sampler_list):
                raise channel["sampler"].error(f"expected an index into {anim.where}.samplers (0 to {len(sampler_list) - 1}), got {s}")
            sampler = sampler_list[s]
            keys = doc.accessor(sampler["input"])[:, 0]
            if len(keys) == 0 or np.any(np.diff(keys) < 0):
                raise sampler["input"].error("expected key times that rise (or stay), got none" if len(keys) == 0 else "expected key times that rise (or stay)")
            mode = sampler["interpolation"].choice("LINEAR", "STEP", "CUBICSPLINE") if sampler.has("interpolation") else "LINEAR"
            values = doc.accessor(sampler["output"])
            width = 4 if prop == "rotation" else 3
            expected = len(keys) * (3 if mode == "CUBICSPLINE" else 1)
            if values.shape != (expected, width):
                raise sampler["output"].error(f"expected {expected} values of {width} for {len(keys)} {mode} keys of {prop}, got {values.shape[0]} of {values.shape[1]}")
            channels.append((node, prop, keys, values, mode))
        if not channels:
            continue
        begin = min(float(k[0]) for _, _, k, _, _ in channels)
        end = max(float(k[-1]) for _, _, k, _, _ in channels)
        if rate <= 0:  # the keys' own rate (the median spacing of the densest channel), at least 24 fps
            spacings = [float(np.median(np.diff(k))) for _, _, k, _, _ in channels if len(k) > 1]
            spacing = min(spacings) if spacings else 1.0 / 30.0
            fps = float(np.clip(round(1.0 / spacing), 24, 240)) if spacing > 0 else 240.0
        else:
            fps = rate
        frames = _frames(anim, begin, end, fps)
        times = begin + np.arange(frames) / fps
        trs: dict[int, dict[str, Any]] = {}
        for n in chain:
            if nodes[n].has("matrix"):
                continue
            local = _local_matrix(nodes[n])
            entry = nodes[n]
            trs[n] = {
                "translation": np.tile(local[:3, 3], (frames, 1)),
                "rotation": np.tile(entry["rotation"].numbers(4) if entry.has("rotation") else [0.0, 0.0, 0.0, 1.0], (frames, 1)),
                "scale": np.tile(entry["scale"].numbers(3) if entry.has("scale") else [1.0, 1.0, 1.0], (frames, 1)),
            }
        for node, prop, keys, values, mode in channels:
            trs[node][prop] = _sample(times, keys, values, mode, prop == "rotation")
        local = np.repeat(static[None], frames, axis=0)
        for n, parts in trs.items():
            x, y, z, w = parts["rotation"].T
            q = np.stack((w, x, y, z), axis=-1)
            norms = np.linalg.norm(q, axis=-1)
            if not np.all(norms > 1e-12):
                raise anim.error(f"rotates nodes[{n}] by a zero quaternion at {float(times[int(np.argmin(norms))]):g} s")
            m = rot.to_matrix(q / norms[:, None]) * parts["scale"][:, None, :]
            local[:, chain_index[n], :3, :3] = m
            local[:, chain_index[n], :3, 3] = parts["translation"]
        name = anim.get("name")
        takes.append((name.text() if name is not None and isinstance(name.raw, str) and name.raw else f"animation{a}", world_of(local), fps))
    if not takes and not options.bind_pose:
        raise InputError(path, "has a skeleton but no animation of it; nothing to read as motion")
    fps = takes[0][2] if takes else 30.0
    names = []
    for n in order:
        name = nodes[n].get("name")
        names.append(name.raw if name is not None and isinstance(name.raw, str) and name.raw else f"joint{n}")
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
        mesh = skinned_mesh(doc, {n: motions[0].skeleton.names[i] for i, n in enumerate(order)})
        if mesh is not None:
            factor = motions[0].source.meters_per_unit
            mesh = mesh if factor == 1.0 else mesh.scaled(factor)
            motions = [m.replace(mesh=mesh) for m in motions]
    return motions
