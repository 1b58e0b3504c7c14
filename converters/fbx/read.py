"""FBX reader on ``ufbx`` (PyPI): the skeleton and every take as a clip, in meters, +Y up.

What is read
    The deforming skeleton: the bone tree the skin's clusters hang on when the file has a skin,
    else the largest bone tree (IK helpers, controls and effectors in other trees are left out).
    Leaf bones named ``*_end`` (Blender's and Maya's tip bones) become end sites. Every animation
    stack is a clip (``<file>@<take>`` when there are several), sampled at the file's frame rate
    over the stack's time span.

How
    ufbx converts the file's axes and unit to right-handed +Y up (front +Z) and meters when it
    loads. Each frame, every node from the scene root down to the skeleton is evaluated by ufbx
    (pre/post rotations, pivots, rotation orders and inherit types are its business) and composed
    into world matrices; joint rotations are taken from those with the scale divided out, offsets
    from the rest (default) pose, so scaled parents (Blender's armature objects) come out right.
    A declared unit that makes the skeleton implausibly tall or short for a humanoid (the CMU
    files: centimetres declared, CMU units x 100 stored) is replaced by a detected one, with a
    warning; ``stages.import.units`` overrides.

Every ufbx element is reached through :class:`~.scene.FbxScene`, which keeps the bindings'
reference counts straight (they crash the interpreter otherwise); everything is copied into numpy
arrays before the scene is freed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline.errors import ConfigError, InputError
from mocap.pipeline.formats import ReadOptions, Warn
from mocap.pipeline.motion import MAX_FRAME_TIME_S, MAX_FRAMES, MIN_FRAME_TIME_S, Motion

from ..world_pose import SampledScene, motions_from_world
from .mesh import read_skinned_mesh
from .mesh import ufbx_matrix as _matrix
from .sample import baked_world
from .scene import FbxScene

__all__ = ["read_fbx"]

_INSTALL_HINT = "pip install ufbx"


def _ufbx() -> Any:
    try:
        import ufbx
    except ImportError:
        raise ConfigError(f"reading FBX needs the ufbx package; install it with `{_INSTALL_HINT}`") from None
    return ufbx


def _tree(fbx: FbxScene) -> tuple[dict[int, Any], dict[int, int], list[int]]:
    """Nodes by element id, each node's parent id, and the ids in depth-first order (parents first),
    walked down from the scene root."""
    nodes: dict[int, Any] = {}
    parent: dict[int, int] = {}
    order: list[int] = []
    for node, up in fbx.walk():
        key = int(node.element_id)
        nodes[key] = node
        parent[key] = -1 if up is None else int(up.element_id)
        order.append(key)
    return nodes, parent, order


def _pick_skeleton(bone: dict[int, bool], parent: dict[int, int], order: list[int]) -> int | None:
    """The id of the root of the largest bone tree (the deforming skeleton; IK helpers and controls
    form smaller trees of their own), or ``None`` when the file has no bones.

    (The largest tree is the skeleton the skin's clusters name in every file seen, with a control
    bone above the hips kept as the root when there is one.)"""
    if not any(bone.values()):
        return None

    def tree_root(key: int) -> int:
        while parent[key] >= 0 and bone[parent[key]]:
            key = parent[key]
        return key

    counts: dict[int, int] = {}
    for key in order:
        if bone[key]:
            root = tree_root(key)
            counts[root] = counts.get(root, 0) + 1
    return max(counts, key=lambda k: counts[k])


def _extract(fbx: FbxScene, path: Path) -> dict[str, Any]:
    """Everything the Motion needs, as plain Python and numpy values."""
    ufbx, scene = fbx.ufbx, fbx.scene
    nodes, parent_of, order = _tree(fbx)
    is_bone = {k: bool(nodes[k].attrib_type == ufbx.ElementType.BONE) for k in order}
    root = _pick_skeleton(is_bone, parent_of, order)
    if root is None:
        raise InputError(path, "has no skeleton (no bone nodes); mocap reads skeletal animation")
    children: dict[int, list[int]] = {}
    for key in order:
        children.setdefault(parent_of[key], []).append(key)
    joints: list[int] = []
    parents: list[int] = []
    sites: list[tuple[int, int]] = []

    def walk(key: int, parent: int) -> None:
        kids = [c for c in children.get(key, []) if is_bone[c]]
        if parent >= 0 and not kids and str(nodes[key].name).lower().endswith("_end"):
            sites.append((parent, key))
            return
        index = len(joints)
        joints.append(key)
        parents.append(parent)
        for child in kids:
            walk(child, index)

    walk(root, -1)
    # Nodes to evaluate: the root's ancestors below the scene root (their transforms move it), the
    # skeleton, and the end sites.
    ancestors = []
    key = parent_of[root]
    while key >= 0 and parent_of[key] >= 0:
        ancestors.append(key)
        key = parent_of[key]
    ancestors.reverse()
    evaluated = ancestors + joints + [k for _, k in sites]
    rest = np.array([_matrix(nodes[k].node_to_world) for k in evaluated])
    typed = [int(nodes[k].typed_id) for k in evaluated]
    position = {k: i for i, k in enumerate(evaluated)}
    up = [position.get(parent_of[k], -1) for k in evaluated]
    top = parent_of[evaluated[0]]
    base = _matrix(nodes[top].node_to_world) if top >= 0 else np.eye(4)
    fps = float(scene.settings.frames_per_second) or 30.0
    if not 1.0 / float(MAX_FRAME_TIME_S) <= fps <= 1.0 / float(MIN_FRAME_TIME_S):
        raise InputError(path, f"GlobalSettings: frame rate {fps:g} fps; expected {1 / float(MAX_FRAME_TIME_S):g} to {1 / float(MIN_FRAME_TIME_S):g}")
    takes = []
    for stack in fbx.items(scene.anim_stacks):
        begin, end = float(stack.time_begin), float(stack.time_end)
        span = (end - begin) * fps
        if not -1.0 < span < MAX_FRAMES:  # NaN fails too
            raise InputError(path, f"take {str(stack.name)!r} runs from {begin:g} to {end:g} s: {span:.3g} frames at {fps:g} fps; "
                                   f"expected 0 to {MAX_FRAMES}")
        frames = max(1, int(round(span)) + 1)
        anim = stack.anim
        joint_slice = slice(len(ancestors), len(ancestors) + len(joints))
        world = baked_world(fbx, anim, [nodes[k] for k in evaluated], up, base, begin + np.arange(frames) / fps, fps, joint_slice)
        if world is not None:
            takes.append((str(stack.name), world))
            continue
        world = np.empty((frames, len(evaluated), 4, 4))
        for f in range(frames):
            # ufbx evaluates the whole transform stack (inherit modes such as Maya's segment scale
            # compensation included); the evaluated scene is freed before the next frame.
            with fbx.evaluate(anim, begin + f / fps) as state:
                evaluated_nodes = state.items(state.scene.nodes)
                for i, t in enumerate(typed):
                    world[f, i] = _matrix(evaluated_nodes[t].node_to_world)
                del evaluated_nodes
        takes.append((str(stack.name), world))
    first = len(ancestors)
    return {
        "names": [str(nodes[k].name) for k in joints],
        "parents": parents,
        "site_parents": [p for p, _ in sites],
        "joint_slice": slice(first, first + len(joints)),
        "site_slice": slice(first + len(joints), len(evaluated)),
        "rest": rest,
        "takes": takes,
        "fps": fps,
        "declared_unit_m": float(scene.settings.original_unit_meters),
        "up": str(scene.settings.original_axis_up.name).lower(),
    }


def read_fbx(path: Path, options: ReadOptions = ReadOptions(), warn: Warn = lambda _: None) -> list[Motion]:
    """Read an FBX file into one clip per animation stack, in meters, +Y up."""
    path = Path(path)
    ufbx = _ufbx()
    try:
        fbx = FbxScene.load(
            ufbx,
            path,
            target_axes=ufbx.axes_right_handed_y_up,
            target_unit_meters=1.0,
            load_external_files=False,
            ignore_embedded=True,
        )
    except ufbx.UfbxError as exc:
        raise InputError(path, f"not a readable FBX file ({type(exc).__name__.removesuffix('Error')}: {exc})") from None
    with fbx, np.errstate(all="ignore"):  # a file's NaN keys are refused once sampled, without a warning per operation
        data = _extract(fbx, path)
        motions = motions_from_world(path, SampledScene(**data), "fbx", options, warn)
        mesh = read_skinned_mesh(fbx, path, motions[0].skeleton.names, warn) if options.mesh else None
    if mesh is not None:
        factor = motions[0].source.meters_per_unit / data["declared_unit_m"]
        mesh = mesh if factor == 1.0 else mesh.scaled(factor)
        motions = [m.replace(mesh=mesh) for m in motions]
    return motions
