"""World matrices of FBX nodes on every frame of a take, from ufbx's baked animation.

ufbx bakes each animated node's local transform (pre/post rotations, pivots, offsets and rotation
order folded in) into translation, rotation and scale keys, resampled at the file's frame rate;
here the keys are read once into arrays, interpolated at the frame times (linear, quaternions by
normalised lerp on the shorter arc: the keys sit on the frames, so this only matters between keys
ufbx kept off the grid) and composed down the tree with numpy. That is about twenty times faster
than evaluating the scene frame by frame, and the same numbers for nodes that inherit their
parent's transform normally. A node that does not (Maya's segment scale compensation, FBX's
``RrSs`` inherit type) makes :func:`baked_world` answer ``None``, and the caller evaluates the scene
frame by frame instead.
"""

from __future__ import annotations

from itertools import chain
from operator import attrgetter
from typing import Any

import numpy as np

from mocap.pipeline import rotations as rot

from ..world_pose import JointLocals
from .scene import FbxScene

__all__ = ["baked_world"]

_KEY_TIME = attrgetter("time")
_VALUE = attrgetter("value")


def _keys(keys: Any, width: int, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Key times ``(K,)`` and values ``(K, width)`` of a baked key list (ufbx's Vec3 and Quat
    values are tuples, x y z [w]: read flat, without a Python object per component). A list with a
    key on every frame (what the bake resamples to) takes the frame times without reading its own."""
    count = len(keys)
    values = np.fromiter(chain.from_iterable(map(_VALUE, keys)), dtype=np.float64, count=width * count).reshape(-1, width)
    if count == len(times) > 1:
        probe = list(range(0, count, max(1, count // 16))) + [count - 1]
        if np.allclose([keys[i].time for i in probe], times[probe], rtol=0.0, atol=1e-9):
            return times, values
    return np.fromiter(map(_KEY_TIME, keys), dtype=np.float64, count=count), values


def _vec3_keys(keys: Any, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return _keys(keys, 3, times)


def _quat_keys(keys: Any, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    key_times, xyzw = _keys(keys, 4, times)
    return key_times, xyzw[:, [3, 0, 1, 2]]


def _at(times: np.ndarray, keys_t: np.ndarray, keys_v: np.ndarray, *, quaternion: bool) -> np.ndarray:
    """Key values ``(K, C)`` at ``times`` ``(F,)``: held before the first key and after the last."""
    if len(keys_t) == 1:
        return np.broadcast_to(keys_v[0], (len(times), keys_v.shape[1])).copy()
    if keys_t is times:
        return keys_v  # one key on every frame (what the bake resampled to)
    upper = np.clip(np.searchsorted(keys_t, times, side="right"), 1, len(keys_t) - 1)
    lower = upper - 1
    span = keys_t[upper] - keys_t[lower]
    u = np.clip((times - keys_t[lower]) / np.where(span > 0, span, 1.0), 0.0, 1.0)[:, None]
    a, b = keys_v[lower], keys_v[upper]
    if quaternion:
        b = np.where(np.sum(a * b, axis=1, keepdims=True) < 0.0, -b, b)
        out = a * (1.0 - u) + b * u
        return out / np.linalg.norm(out, axis=1, keepdims=True)
    return a * (1.0 - u) + b * u


def _trs(translation: np.ndarray, rotation: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """4x4 matrices ``(F, 4, 4)`` of translation ``(F, 3)``, rotation (w, x, y, z) ``(F, 4)``, scale ``(F, 3)``."""
    w, x, y, z = rotation.T
    out = np.zeros((len(rotation), 4, 4))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - w * z)
    out[:, 0, 2] = 2 * (x * z + w * y)
    out[:, 1, 0] = 2 * (x * y + w * z)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - w * x)
    out[:, 2, 0] = 2 * (x * z - w * y)
    out[:, 2, 1] = 2 * (y * z + w * x)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    out[:, :3, :3] *= scale[:, None, :]
    out[:, :3, 3] = translation
    out[:, 3, 3] = 1.0
    return out


def baked_world(
    fbx: FbxScene, anim: Any, nodes: list[Any], parents: list[int], base: np.ndarray, times: np.ndarray, fps: float, joints: slice
) -> JointLocals | np.ndarray | None:
    """The poses of ``nodes`` at ``times`` (seconds), or ``None``.

    ``parents[i]`` is the index in ``nodes`` of node i's parent, or -1 for the top node, whose
    parent (the scene root, which carries ufbx's axis and unit conversion) has world matrix ``base``
    ``(4, 4)``; the skeleton's joints are ``nodes[joints]``, root first. When every scale on the way
    is uniform the answer is the joints' local poses (:class:`JointLocals`: only the root is
    composed into the world, no matrix is split again); else world matrices ``(F, N, 4, 4)``.
    """
    normal = fbx.ufbx.InheritMode.NORMAL
    if any(node.inherit_mode != normal for node in nodes):
        return None
    baked = fbx.ufbx.bake_anim(fbx.scene, anim, resample_rate=fps, key_reduction_enabled=False)
    try:
        by_id = {int(b.typed_id): b for b in baked.nodes}
        local = []
        for node in nodes:
            b = by_id.get(int(node.typed_id))
            if b is None:
                t = node.local_transform
                local.append(
                    (
                        np.array([[t.translation.x, t.translation.y, t.translation.z]]),
                        np.array([[t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]]),
                        np.array([[t.scale.x, t.scale.y, t.scale.z]]),
                    )
                )
            else:
                local.append(
                    (
                        _at(times, *_vec3_keys(b.translation_keys, times), quaternion=False),
                        _at(times, *_quat_keys(b.rotation_keys, times), quaternion=True),
                        _at(times, *_vec3_keys(b.scale_keys, times), quaternion=False),
                    )
                )
        del by_id
    finally:
        baked.free()
    base_scale = np.linalg.norm(base[:3, :3], axis=0)
    uniform = np.ptp(base_scale) <= 1e-9 * base_scale.max() and all(np.ptp(s, axis=1).max() <= 1e-9 * max(1e-300, float(np.abs(s).max())) for _, _, s in local)
    if not uniform:
        return _compose_matrices(local, parents, base, len(times))
    return _joint_locals(local, parents, base, base_scale[0], len(times), joints)


def _compose_matrices(local: list[tuple[np.ndarray, np.ndarray, np.ndarray]], parents: list[int], base: np.ndarray, frames: int) -> np.ndarray:
    world = np.empty((frames, len(local), 4, 4))
    for i, (t, r, s) in enumerate(local):
        up = parents[i]
        world[:, i] = (world[:, up] if up >= 0 else base) @ _trs(t, r, s)
    return world


def _joint_locals(
    local: list[tuple[np.ndarray, np.ndarray, np.ndarray]], parents: list[int], base: np.ndarray, base_scale: float, frames: int, joints: slice
) -> JointLocals:
    """The root composed into the world through the nodes above it; the other joints' local
    rotations as baked and their translations times their parent's world scale (uniform)."""
    root = joints.start
    pos, quat, scale = base[:3, 3], rot.from_matrix(base[:3, :3] / base_scale), np.full(frames, base_scale)
    chain_to_root = []
    i = root
    while i >= 0:
        chain_to_root.append(i)
        i = parents[i]
    world_scale: dict[int, np.ndarray] = {}
    for i in reversed(chain_to_root):
        t, r, s = local[i]
        pos = pos + scale[:, None] * rot.rotate(quat, t)
        quat = rot.multiply(quat, r)
        scale = scale * s[:, 0]
        world_scale[i] = scale
    count = joints.stop - joints.start
    translations = np.empty((frames, count, 3))
    rotations = np.empty((frames, count, 4))
    translations[:, 0] = pos
    rotations[:, 0] = quat
    for i in range(root + 1, joints.stop):
        t, r, s = local[i]
        parent_scale = world_scale[parents[i]]
        translations[:, i - root] = parent_scale[:, None] * t
        rotations[:, i - root] = r
        world_scale[i] = parent_scale * s[:, 0]
    return JointLocals(root_position=np.broadcast_to(pos, (frames, 3)).copy(), root_rotation=np.broadcast_to(quat, (frames, 4)).copy(), translations=translations, rotations=rotations)
