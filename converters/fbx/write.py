"""Binary FBX 7.4 writer: a skeleton of LimbNodes with one take of its animation.

The file
    The container (records, properties, header and footer) is :mod:`.binary`; the document
    around the objects (header extension, documents, definitions with property templates, takes)
    is :mod:`.document`; ``converters/README.md`` says what Autodesk's FBX SDK and assimp need
    of each. What is written:

    - ``GlobalSettings``: axes (+Y up, front +Z, or +Z up, front -Y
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

from fractions import Fraction
from pathlib import Path

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import Z_UP_TO_Y_UP, change_basis, unit_for_writing, whole_frame_rate
from mocap.pipeline.formats import Warn, WriteOptions
from mocap.pipeline.kinematics import bind_matrices
from mocap.pipeline.motion import Motion

from .binary import Int64, Node, encode_file
from .document import P, definitions, documents, header_records, takes
from .write_mesh import add_mesh

__all__ = ["write_fbx", "KTIME_PER_SECOND"]

KTIME_PER_SECOND = 46186158000
#: FBX time modes with a fixed rate (frames per second -> mode); other rates use 14 (custom).
_TIME_MODES = {120: 1, 100: 2, 60: 3, 50: 4, 48: 5, 30: 6, 25: 10, 24: 11, 1000: 12, 96: 15, 72: 16}
_CUSTOM_TIME_MODE = 14
_ZERO_LENGTH_M = 1e-6
#: Key attributes of every key: linear interpolation (FBX's eInterpolationLinear), one set for all.
_LINEAR = 0x4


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
    take = motion.name or "Take 001"
    records = header_records(f"mocap {_version()}")

    settings = Node("GlobalSettings")
    settings.add("Version", 1000)
    p70 = settings.add("Properties70")
    axes = (1, 1, 2, 1) if up_axis == "y" else (2, 1, 1, -1)  # up axis, sign, front axis, sign
    for name, value in zip(("UpAxis", "UpAxisSign", "FrontAxis", "FrontAxisSign"), axes):
        P(p70, name, "int", "Integer", "", value)
    P(p70, "CoordAxis", "int", "Integer", "", 0)
    P(p70, "CoordAxisSign", "int", "Integer", "", 1)
    P(p70, "OriginalUpAxis", "int", "Integer", "", axes[0])
    P(p70, "OriginalUpAxisSign", "int", "Integer", "", 1)
    P(p70, "UnitScaleFactor", "double", "Number", "", meters_per_unit * 100.0)
    P(p70, "OriginalUnitScaleFactor", "double", "Number", "", meters_per_unit * 100.0)
    P(p70, "AmbientColor", "ColorRGB", "Color", "", 0.0, 0.0, 0.0)
    P(p70, "DefaultCamera", "KString", "", "", "Producer Perspective")
    mode, rate = _time_mode(fps)
    P(p70, "TimeMode", "enum", "", "", mode)
    P(p70, "TimeProtocol", "enum", "", "", 2)
    P(p70, "SnapOnFrameMode", "enum", "", "", 0)
    P(p70, "TimeSpanStart", "KTime", "Time", "", Int64(0))
    P(p70, "TimeSpanStop", "KTime", "Time", "", stop)
    P(p70, "CustomFrameRate", "double", "Number", "", rate)
    P(p70, "TimeMarker", "Compound", "", "")
    P(p70, "CurrentTimeMarker", "int", "Integer", "", -1)
    records.append(settings)
    records.extend(documents(take, next(ids)))

    objects = Node("Objects")
    connections = Node("Connections")
    model_ids = []
    for j, name in enumerate(skel.names):
        attribute_id, model_id = Int64(next(ids)), Int64(next(ids))
        model_ids.append(model_id)
        attribute = objects.add("NodeAttribute", attribute_id, f"{name}\x00\x01NodeAttribute", "LimbNode", scope=True)
        attribute.add("TypeFlags", "Skeleton")
        model = objects.add("Model", model_id, f"{name}\x00\x01Model", "LimbNode", scope=True)
        model.add("Version", 232)
        props = model.add("Properties70")
        P(props, "RotationActive", "bool", "", "", 1)
        P(props, "InheritType", "enum", "", "", 1)
        P(props, "DefaultAttributeIndex", "int", "Integer", "", 0)
        t0 = translations[0, j] if j == 0 else offsets[j]
        P(props, "Lcl Translation", "Lcl Translation", "", "A+", *(float(v) for v in t0))
        P(props, "Lcl Rotation", "Lcl Rotation", "", "A+", *(float(v) for v in rest_euler[j]))
        P(props, "Lcl Scaling", "Lcl Scaling", "", "A+", 1.0, 1.0, 1.0)
        model.add("MultiLayer", 0)
        model.add("MultiTake", 0)
        model.add("Shading", True)
        model.add("Culling", "CullingOff")
        connections.add("C", "OO", attribute_id, model_id)
        parent = skel.parents[j]
        connections.add("C", "OO", model_id, Int64(0) if parent < 0 else model_ids[parent])

    stack_id, layer_id = Int64(next(ids)), Int64(next(ids))
    stack = objects.add("AnimationStack", stack_id, f"{take}\x00\x01AnimStack", "", scope=True)
    props = stack.add("Properties70")
    for name in ("LocalStart", "ReferenceStart"):
        P(props, name, "KTime", "Time", "", Int64(0))
    for name in ("LocalStop", "ReferenceStop"):
        P(props, name, "KTime", "Time", "", stop)
    objects.add("AnimationLayer", layer_id, "BaseLayer\x00\x01AnimLayer", "", scope=True)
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
            curve_node = objects.add("AnimationCurveNode", node_id, f"{short}\x00\x01AnimCurveNode", "", scope=True)
            props = curve_node.add("Properties70")
            for axis in range(3):
                P(props, f"d|{'XYZ'[axis]}", "Number", "", "A", float(values[0, axis]))
            connections.add("C", "OO", node_id, layer_id)
            connections.add("C", "OP", node_id, model_ids[j], prop)
            for axis in range(3):
                curve_id = Int64(next(ids))
                curve = objects.add("AnimationCurve", curve_id, "\x00\x01AnimCurve", "", scope=True)
                curve.add("Default", float(values[0, axis]))
                curve.add("KeyVer", 4008)
                curve.add("KeyTime", ktimes)
                curve.add("KeyValueFloat", values[:, axis].astype("<f4"))
                curve.add("KeyAttrFlags", np.array([_LINEAR], dtype="<i4"))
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
            joint_ids=dict(zip(skel.names, model_ids)),
            joint_bind=dict(zip(skel.names, bind_matrices(skel, motion.mesh))),
            to_file=to_file,
            length_scale=1.0 / meters_per_unit,
        )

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
    records.extend((definitions(counts), objects, connections, takes(take, stop)))
    path.write_bytes(encode_file(records))
    return [path]


def _version() -> str:
    from mocap.pipeline import __version__

    return __version__
