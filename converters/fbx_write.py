"""Binary FBX 7.4 writer: a skeleton of LimbNodes with one take of its animation.

The file
    Binary FBX is a tree of node records. Each record holds its absolute end offset, its property
    count and byte length (32-bit in 7.4), its name, typed properties (``I`` int32, ``L`` int64,
    ``D`` double, ``S`` string, ``f``/``d``/``l``/``i`` arrays, here stored raw), then its children
    and a 13-byte null record. What is written:

    - ``FBXHeaderExtension`` and ``GlobalSettings``: axes (+Y up, front +Z, or +Z up, front -Y
      when ``up_axis = "z"``), ``UnitScaleFactor`` (centimetres per file unit), the time mode for the
      clip's frame rate (``CustomFrameRate`` when it is none of FBX's; a rate within 0.01 % of a
      whole number, as BVH's rounded frame times give, is written as that number) and the time span;
    - ``Definitions``: how many objects of each kind follow;
    - ``Objects``: per joint a ``Model`` (``LimbNode``) with its rest ``Lcl Translation`` and
      ``Lcl Rotation`` and a ``NodeAttribute`` (``LimbNode``); one ``AnimationStack`` and
      ``AnimationLayer``; per joint an ``AnimationCurveNode`` for rotation (and for translation on
      the root and on joints whose translation is animated), with an ``AnimationCurve`` per axis
      keyed at every frame;
    - ``Connections`` (object to object, and curve to property) and ``Takes``.

Values
    Lengths are in the source's unit when FBX applications offer it (m, cm, mm, inch, ft), else in
    centimetres (a CMU-unit source), or in ``units`` when set. Rotations are Euler XYZ in degrees (FBX's default order: X applied first, R = Rz Ry Rx), made
    continuous from frame to frame; key values are float32, as FBX stores them. Times are in KTime,
    46186158000 ticks per second. Joint names are kept.
"""

from __future__ import annotations

import struct
from fractions import Fraction
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import Z_UP_TO_Y_UP, change_basis, unit_for_writing, whole_frame_rate
from mocap.pipeline.formats import Warn, WriteOptions
from mocap.pipeline.kinematics import bind_matrices
from mocap.pipeline.motion import Motion

from .fbx_write_mesh import add_mesh

__all__ = ["write_fbx", "KTIME_PER_SECOND"]

KTIME_PER_SECOND = 46186158000
_VERSION = 7400
_HEADER = b"Kaydara FBX Binary  \x00\x1a\x00" + struct.pack("<I", _VERSION)
_NULL_RECORD = b"\x00" * 13
_FOOTER_ID = bytes.fromhex("fa bc ab 09 d0 c8 d4 66 b1 76 fb 83 1c f7 26 7e")
_FOOTER_MAGIC = bytes.fromhex("f8 5a 8c 6a de f5 d9 7e ec e9 0c e3 75 8f 29 0b")
#: FBX time modes with a fixed rate (frames per second -> mode); other rates use 14 (custom).
_TIME_MODES = {120: 1, 100: 2, 60: 3, 50: 4, 48: 5, 30: 6, 25: 10, 24: 11, 1000: 12, 96: 15, 72: 16}
_CUSTOM_TIME_MODE = 14
_ZERO_LENGTH_M = 1e-6


class Node:
    """One record: a name, typed properties and children."""

    __slots__ = ("name", "props", "children")

    def __init__(self, name: str, *props: Any, children: Sequence["Node"] = ()) -> None:
        self.name = name
        self.props = props
        self.children = list(children)

    def add(self, name: str, *props: Any) -> "Node":
        child = Node(name, *props)
        self.children.append(child)
        return child


def _array(code: bytes, values: np.ndarray) -> bytes:
    data = np.ascontiguousarray(values).tobytes()
    return code + struct.pack("<III", len(values), 0, len(data)) + data


def _prop(value: Any) -> bytes:
    if isinstance(value, bool):
        return b"C" + (b"\x01" if value else b"\x00")
    if isinstance(value, Int64):
        return b"L" + struct.pack("<q", int(value))
    if isinstance(value, int):
        return b"I" + struct.pack("<i", value)
    if isinstance(value, float):
        return b"D" + struct.pack("<d", value)
    if isinstance(value, str):
        data = value.encode("utf-8")
        return b"S" + struct.pack("<I", len(data)) + data
    if isinstance(value, np.ndarray):
        code = {np.dtype("<f4"): b"f", np.dtype("<f8"): b"d", np.dtype("<i8"): b"l", np.dtype("<i4"): b"i"}[value.dtype]
        return _array(code, value)
    raise TypeError(f"FBX property of type {type(value).__name__}")


class Int64(int):
    """An int written as an FBX ``L`` (int64) property: object ids and times."""


def _encode(node: Node, offset: int, out: list[bytes]) -> int:
    """Append ``node``'s record to ``out``; returns the offset after it."""
    name = node.name.encode("ascii")
    props = b"".join(_prop(p) for p in node.props)
    header_at = len(out)
    out.append(b"")  # the record header, filled in once the children's size is known
    out.append(name)
    out.append(props)
    position = offset + 13 + len(name) + len(props)
    for child in node.children:
        position = _encode(child, position, out)
    if node.children or not node.props:
        out.append(_NULL_RECORD)
        position += len(_NULL_RECORD)
    out[header_at] = struct.pack("<IIIB", position, len(node.props), len(props), len(name))
    return position


def _p(parent: Node, name: str, kind: str, label: str, flags: str, *values: Any) -> None:
    parent.add("P", name, kind, label, flags, *values)


def _time_mode(fps: Fraction) -> tuple[int, float]:
    if fps.denominator == 1 and int(fps) in _TIME_MODES:
        return _TIME_MODES[int(fps)], float(fps)
    return _CUSTOM_TIME_MODE, float(fps)


def _continuous_degrees(angles: np.ndarray) -> np.ndarray:
    """Euler angles ``(F, ..., 3)`` in degrees with the 360-degree jumps between frames taken out."""
    return np.rad2deg(np.unwrap(np.deg2rad(angles), axis=0))


def _euler_xyz_deg(quats: np.ndarray) -> np.ndarray:
    """FBX Lcl Rotation (x, y, z) in degrees of rotations ``(..., 4)``: R = Rz Ry Rx."""
    zyx = np.rad2deg(rot.to_euler(quats, "ZYX"))
    return zyx[..., ::-1]


def write_fbx(motion: Motion, path: Path, options: WriteOptions = WriteOptions(), warn: Warn = lambda _: None) -> list[Path]:
    """Write ``motion`` as a binary FBX 7.4 file at ``path``; returns ``[path]``."""
    path = Path(path)
    skel = motion.skeleton
    _, meters_per_unit = unit_for_writing(motion.source, options.units, uncommon_fallback="cm")  # FBX's own default
    up_axis = motion.source.up_axis if options.up_axis == "source" else options.up_axis
    offsets = np.array(skel.offsets_m)
    # A zero-length bone read back from another tool carries float noise (1e-7 m); Blender gives
    # such a bone a direction from that noise and its children drift by 0.1 mm: write zero.
    offsets[np.linalg.norm(offsets, axis=1) < _ZERO_LENGTH_M] = 0.0
    translations = motion.joint_translations_m()
    if motion.local_translations_m is None:
        translations[:, 1:] = offsets[1:]
    quats = np.array(motion.local_rotations_quat_wxyz)
    rest = np.array(skel.rest_rotations_quat_wxyz)
    if up_axis == "z":
        (offsets, translations), (quats, rest) = change_basis(
            rot.conjugate(Z_UP_TO_Y_UP), positions=(offsets, translations), rotations=(quats, rest)
        )
    offsets = offsets / meters_per_unit
    translations = translations / meters_per_unit
    euler = _continuous_degrees(_euler_xyz_deg(quats))
    rest_euler = _euler_xyz_deg(rest)
    frames = motion.num_frames
    fps = whole_frame_rate(1 / motion.frame_time_s)
    ktimes = (np.arange(frames, dtype=np.int64) * KTIME_PER_SECOND * fps.denominator) // fps.numerator
    ktimes = ktimes.astype("<i8")
    stop = Int64(int(ktimes[-1]))

    ids = iter(range(1_000_000, 10**9))
    root = Node("")
    header = root.add("FBXHeaderExtension")
    header.add("FBXHeaderVersion", 1003)
    header.add("FBXVersion", _VERSION)
    header.add("Creator", "mocap")
    root.add("Creator", "mocap")

    settings = root.add("GlobalSettings")
    settings.add("Version", 1000)
    p70 = settings.add("Properties70")
    axes = (1, 1, 2, 1) if up_axis == "y" else (2, 1, 1, -1)  # up axis, sign, front axis, sign
    for name, value in zip(("UpAxis", "UpAxisSign", "FrontAxis", "FrontAxisSign"), axes):
        _p(p70, name, "int", "Integer", "", value)
    _p(p70, "CoordAxis", "int", "Integer", "", 0)
    _p(p70, "CoordAxisSign", "int", "Integer", "", 1)
    _p(p70, "OriginalUpAxis", "int", "Integer", "", axes[0])
    _p(p70, "OriginalUpAxisSign", "int", "Integer", "", 1)
    _p(p70, "UnitScaleFactor", "double", "Number", "", meters_per_unit * 100.0)
    _p(p70, "OriginalUnitScaleFactor", "double", "Number", "", meters_per_unit * 100.0)
    mode, rate = _time_mode(fps)
    _p(p70, "TimeMode", "enum", "", "", mode)
    _p(p70, "TimeSpanStart", "KTime", "Time", "", Int64(0))
    _p(p70, "TimeSpanStop", "KTime", "Time", "", stop)
    _p(p70, "CustomFrameRate", "double", "Number", "", rate)

    objects = Node("Objects")
    connections = Node("Connections")
    model_ids = []
    for j, name in enumerate(skel.names):
        attribute_id, model_id = Int64(next(ids)), Int64(next(ids))
        model_ids.append(model_id)
        attribute = objects.add("NodeAttribute", attribute_id, f"{name}\x00\x01NodeAttribute", "LimbNode")
        attribute.add("TypeFlags", "Skeleton")
        model = objects.add("Model", model_id, f"{name}\x00\x01Model", "LimbNode")
        model.add("Version", 232)
        props = model.add("Properties70")
        _p(props, "RotationActive", "bool", "", "", 1)
        _p(props, "InheritType", "enum", "", "", 1)
        _p(props, "DefaultAttributeIndex", "int", "Integer", "", 0)
        t0 = translations[0, j] if j == 0 else offsets[j]
        _p(props, "Lcl Translation", "Lcl Translation", "", "A", *(float(v) for v in t0))
        _p(props, "Lcl Rotation", "Lcl Rotation", "", "A", *(float(v) for v in rest_euler[j]))
        _p(props, "Lcl Scaling", "Lcl Scaling", "", "A", 1.0, 1.0, 1.0)
        model.add("Shading", True)
        model.add("Culling", "CullingOff")
        connections.add("C", "OO", attribute_id, model_id)
        parent = skel.parents[j]
        connections.add("C", "OO", model_id, Int64(0) if parent < 0 else model_ids[parent])

    stack_id, layer_id = Int64(next(ids)), Int64(next(ids))
    take = motion.name or "Take 001"
    stack = objects.add("AnimationStack", stack_id, f"{take}\x00\x01AnimStack", "")
    props = stack.add("Properties70")
    for name in ("LocalStart", "ReferenceStart"):
        _p(props, name, "KTime", "Time", "", Int64(0))
    for name in ("LocalStop", "ReferenceStop"):
        _p(props, name, "KTime", "Time", "", stop)
    objects.add("AnimationLayer", layer_id, "BaseLayer\x00\x01AnimLayer", "")
    connections.add("C", "OO", layer_id, stack_id)

    moving = np.ptp(translations, axis=0).max(axis=1) > 1e-9 if frames > 1 else np.zeros(skel.num_joints, dtype=bool)
    curves = curve_nodes = 0
    for j in range(skel.num_joints):
        channels = [("R", "Lcl Rotation", euler[:, j])]
        if j == 0 or moving[j]:
            channels.insert(0, ("T", "Lcl Translation", translations[:, j]))
        for short, prop, values in channels:
            node_id = Int64(next(ids))
            curve_nodes += 1
            curve_node = objects.add("AnimationCurveNode", node_id, f"{short}\x00\x01AnimCurveNode", "")
            props = curve_node.add("Properties70")
            for axis in range(3):
                _p(props, f"d|{'XYZ'[axis]}", "Number", "", "A", float(values[0, axis]))
            connections.add("C", "OO", node_id, layer_id)
            connections.add("C", "OP", node_id, model_ids[j], prop)
            for axis in range(3):
                curve_id = Int64(next(ids))
                curve = objects.add("AnimationCurve", curve_id, "\x00\x01AnimCurve", "")
                curve.add("Default", float(values[0, axis]))
                curve.add("KeyVer", 4008)
                curve.add("KeyTime", ktimes)
                curve.add("KeyValueFloat", values[:, axis].astype("<f4"))
                curve.add("KeyAttrFlags", np.array([0x4], dtype="<i4"))  # linear interpolation
                curve.add("KeyAttrDataFloat", np.zeros(4, dtype="<f4"))
                curve.add("KeyAttrRefCount", np.array([frames], dtype="<i4"))
                connections.add("C", "OP", curve_id, node_id, f"d|{'XYZ'[axis]}")
                curves += 1

    extra: dict[str, int] = {}
    if motion.mesh is not None:
        to_file = rot.to_matrix(rot.conjugate(Z_UP_TO_Y_UP)) if up_axis == "z" else np.eye(3)
        extra = add_mesh(
            motion.mesh,
            objects=objects,
            connections=connections,
            ids=ids,
            int64=Int64,
            joint_ids=dict(zip(skel.names, model_ids)),
            joint_bind=dict(zip(skel.names, bind_matrices(skel, motion.mesh))),
            to_file=to_file,
            length_scale=1.0 / meters_per_unit,
            p=_p,
        )

    definitions = root.add("Definitions")
    definitions.add("Version", 100)
    counts = {
        "GlobalSettings": 1,
        "NodeAttribute": skel.num_joints,
        "Model": skel.num_joints,
        "AnimationStack": 1,
        "AnimationLayer": 1,
        "AnimationCurveNode": curve_nodes,
        "AnimationCurve": curves,
    }
    for kind, count in extra.items():
        counts[kind] = counts.get(kind, 0) + count
    definitions.add("Count", sum(counts.values()))
    for kind, count in counts.items():
        definitions.add("ObjectType", kind).add("Count", count)
    root.children.extend((objects, connections))
    takes = root.add("Takes")
    takes.add("Current", take)
    entry = takes.add("Take", take)
    entry.add("FileName", f"{take}.tak")
    entry.add("LocalTime", Int64(0), stop)
    entry.add("ReferenceTime", Int64(0), stop)

    out: list[bytes] = [_HEADER]
    position = len(_HEADER)
    for child in root.children:
        position = _encode(child, position, out)
    out.append(_NULL_RECORD)
    position += len(_NULL_RECORD)
    out.append(_FOOTER_ID + b"\x00" * 4)
    position += 20
    out.append(b"\x00" * (-position % 16))
    out.append(struct.pack("<I", _VERSION) + b"\x00" * 120 + _FOOTER_MAGIC)
    path.write_bytes(b"".join(out))
    return [path]
