"""The parts of an FBX 7.4 document around its objects: header extension, global settings,
documents, references, definitions with property templates, and takes.

What the readers studios use need of them (Autodesk's FBX SDK, as in MotionBuilder, Maya, 3ds Max,
Unreal and Unity, and assimp), found by their behaviour on files that differ in one part only
(``converters/README.md`` has the findings):

- ``FBXHeaderExtension`` with ``EncryptionType`` 0 and a ``CreationTimeStamp``, and the top-level
  ``FileId`` and ``CreationTime`` (:mod:`.binary`): without them the SDK reads no object.
- ``Documents`` (one document whose ``ActiveAnimStackName`` is the take) and ``References``, as
  every SDK-written file has them.
- ``Definitions``: each object type with its count, and a ``PropertyTemplate`` with the defaults
  of the properties the objects leave out (``FbxNode``, ``FbxAnimStack``, ``FbxAnimLayer``,
  ``FbxAnimCurveNode``, ``FbxMesh``, ``FbxSurfaceLambert``); the values are the SDK's defaults.
- ``Takes``: the take with its local and reference time span.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .binary import CREATION_TIME, FILE_ID, VERSION, Int64, Node, Raw

__all__ = ["P", "header_records", "documents", "definitions", "takes"]


def P(parent: Node, name: str, kind: str, label: str, flags: str, *values: Any) -> None:  # noqa: N802 - the record's name
    """A ``P`` property record of a ``Properties70``."""
    parent.add("P", name, kind, label, flags, *values)


def header_records(creator: str) -> list[Node]:
    """``FBXHeaderExtension``, ``FileId``, ``CreationTime`` and ``Creator``."""
    header = Node("FBXHeaderExtension")
    header.add("FBXHeaderVersion", 1003)
    header.add("FBXVersion", VERSION)
    header.add("EncryptionType", 0)
    stamp = header.add("CreationTimeStamp")
    for name, value in (("Version", 1000), ("Year", 1970), ("Month", 1), ("Day", 1), ("Hour", 10), ("Minute", 0), ("Second", 0), ("Millisecond", 0)):
        stamp.add(name, value)
    header.add("Creator", creator)
    info = header.add("SceneInfo", "GlobalInfo\x00\x01SceneInfo", "UserData")
    info.add("Type", "UserData")
    info.add("Version", 100)
    meta = info.add("MetaData")
    meta.add("Version", 100)
    for name in ("Title", "Subject", "Author", "Keywords", "Revision", "Comment"):
        meta.add(name, "")
    props = info.add("Properties70")
    for prefix in ("Original", "LastSaved"):
        P(props, prefix, "Compound", "", "")
        P(props, f"{prefix}|ApplicationVendor", "KString", "", "", "mocap")
        P(props, f"{prefix}|ApplicationName", "KString", "", "", "mocap")
        P(props, f"{prefix}|ApplicationVersion", "KString", "", "", creator.rpartition(" ")[2])
        P(props, f"{prefix}|DateTime_GMT", "DateTime", "", "", "01/01/1970 00:00:00.000")
    return [header, Node("FileId", Raw(FILE_ID)), Node("CreationTime", CREATION_TIME), Node("Creator", creator)]


def documents(take: str, document_id: int) -> list[Node]:
    """``Documents`` and ``References``."""
    docs = Node("Documents")
    docs.add("Count", 1)
    document = docs.add("Document", Int64(document_id), "Scene", "Scene")
    props = document.add("Properties70")
    P(props, "SourceObject", "object", "", "")
    P(props, "ActiveAnimStackName", "KString", "", "", take)
    document.add("RootNode", Int64(0))
    return [docs, Node("References", scope=True)]


# The property templates: for each object type, its template's name and the properties whose
# defaults the objects rely on (the FBX SDK's own defaults).
_TEMPLATES: dict[str, tuple[str, list[tuple[Any, ...]]]] = {
    "Model": ("FbxNode", [
        ("QuaternionInterpolate", "enum", "", "", 0),
        ("RotationOffset", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("RotationPivot", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("ScalingOffset", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("ScalingPivot", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("RotationOrder", "enum", "", "", 0),
        ("RotationSpaceForLimitOnly", "bool", "", "", 0),
        ("PreRotation", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("PostRotation", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("RotationActive", "bool", "", "", 0),
        ("InheritType", "enum", "", "", 0),
        ("ScalingMax", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("DefaultAttributeIndex", "int", "Integer", "", -1),
        ("Lcl Translation", "Lcl Translation", "", "A", 0.0, 0.0, 0.0),
        ("Lcl Rotation", "Lcl Rotation", "", "A", 0.0, 0.0, 0.0),
        ("Lcl Scaling", "Lcl Scaling", "", "A", 1.0, 1.0, 1.0),
        ("Visibility", "Visibility", "", "A", 1.0),
        ("Visibility Inheritance", "Visibility Inheritance", "", "", 1),
    ]),
    "NodeAttribute": ("FbxSkeleton", [
        ("Color", "ColorRGB", "Color", "", 0.8, 0.8, 0.8),
        ("Size", "double", "Number", "", 100.0),
        ("LimbLength", "double", "Number", "H", 1.0),
    ]),
    "AnimationStack": ("FbxAnimStack", [
        ("Description", "KString", "", "", ""),
        ("LocalStart", "KTime", "Time", "", Int64(0)),
        ("LocalStop", "KTime", "Time", "", Int64(0)),
        ("ReferenceStart", "KTime", "Time", "", Int64(0)),
        ("ReferenceStop", "KTime", "Time", "", Int64(0)),
    ]),
    "AnimationLayer": ("FbxAnimLayer", [
        ("Weight", "Number", "", "A", 100.0),
        ("Mute", "bool", "", "", 0),
        ("Solo", "bool", "", "", 0),
        ("Lock", "bool", "", "", 0),
        ("Color", "ColorRGB", "Color", "", 0.8, 0.8, 0.8),
        ("BlendMode", "enum", "", "", 0),
        ("RotationAccumulationMode", "enum", "", "", 0),
        ("ScaleAccumulationMode", "enum", "", "", 0),
        ("BlendModeBypass", "ULongLong", "", "", Int64(0)),
    ]),
    "AnimationCurveNode": ("FbxAnimCurveNode", [("d", "Compound", "", "")]),
    "Geometry": ("FbxMesh", [
        ("Color", "ColorRGB", "Color", "", 0.8, 0.8, 0.8),
        ("BBoxMin", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("BBoxMax", "Vector3D", "Vector", "", 0.0, 0.0, 0.0),
        ("Primary Visibility", "bool", "", "", 1),
        ("Casts Shadows", "bool", "", "", 1),
        ("Receive Shadows", "bool", "", "", 1),
    ]),
    "Material": ("FbxSurfaceLambert", [
        ("ShadingModel", "KString", "", "", "Lambert"),
        ("MultiLayer", "bool", "", "", 0),
        ("EmissiveColor", "Color", "", "A", 0.0, 0.0, 0.0),
        ("EmissiveFactor", "Number", "", "A", 1.0),
        ("AmbientColor", "Color", "", "A", 0.2, 0.2, 0.2),
        ("AmbientFactor", "Number", "", "A", 1.0),
        ("DiffuseColor", "Color", "", "A", 0.8, 0.8, 0.8),
        ("DiffuseFactor", "Number", "", "A", 1.0),
        ("TransparencyFactor", "Number", "", "A", 0.0),
        ("Opacity", "double", "Number", "", 1.0),
    ]),
}


def definitions(counts: Mapping[str, int]) -> Node:
    """``Definitions``: every object type with its count and, where it has one, its template."""
    node = Node("Definitions")
    node.add("Version", 100)
    node.add("Count", sum(counts.values()))
    for kind, count in counts.items():
        entry = node.add("ObjectType", kind)
        entry.add("Count", count)
        if kind in _TEMPLATES:
            name, properties = _TEMPLATES[kind]
            props = entry.add("PropertyTemplate", name).add("Properties70")
            for values in properties:
                P(props, *values)
    return node


def takes(take: str, stop: Int64) -> Node:
    """``Takes``: the one take and its time span."""
    node = Node("Takes")
    node.add("Current", take)
    entry = node.add("Take", take)
    entry.add("FileName", f"{take}.tak")
    entry.add("LocalTime", Int64(0), stop)
    entry.add("ReferenceTime", Int64(0), stop)
    return node
