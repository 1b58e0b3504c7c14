"""The binary FBX container (7.4): node records, typed properties, the header and the footer.

A file is a tree of node records. Each record holds its absolute end offset, its property count and
byte length (32-bit fields in 7.4), its name, its typed properties (``C`` bool, ``I`` int32, ``L``
int64, ``D`` double, ``S`` string, ``f``/``d``/``l``/``i`` arrays, here stored raw), then its
children and a 13-byte null record that closes its scope. What readers need of it:

- A record that is a scope (every object under ``Objects``, however empty) must end in the null
  record even without children: Autodesk's FBX SDK and assimp take an ``AnimationLayer`` written
  without one as having no scope, and drop the whole animation.
- ``FileId`` and ``CreationTime`` at the top level, and the footer after the last record, are one
  set: the FBX SDK checks them against each other and reads a file without them as empty (one
  root node). This writer uses the set Blender's exporter writes (a fixed creation time), so the
  same motion always gives the same bytes.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["Node", "Int64", "Raw", "encode_file", "VERSION", "FILE_ID", "CREATION_TIME"]

VERSION = 7400
#: The file id, creation time and footer id that belong together (Blender's fixed set).
FILE_ID = bytes.fromhex("28b32aebb624ccc2bfc8b02aa92bfcf1")
CREATION_TIME = "1970-01-01 10:00:00:000"
_FOOTER_ID = bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e")
_FOOTER_MAGIC = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
_HEADER = b"Kaydara FBX Binary  \x00\x1a\x00" + struct.pack("<I", VERSION)
_NULL_RECORD = b"\x00" * 13


class Int64(int):
    """An int written as an FBX ``L`` (int64) property: object ids and times."""


class Raw(bytes):
    """Bytes written as an FBX ``R`` (raw) property."""


class Node:
    """One record: a name, typed properties, children, and whether it is a scope (see the module
    docstring) when it has no children."""

    __slots__ = ("name", "props", "children", "scope")

    def __init__(self, name: str, *props: Any, children: Sequence[Node] = (), scope: bool = False) -> None:
        self.name = name
        self.props = props
        self.children = list(children)
        self.scope = scope

    def add(self, name: str, *props: Any, scope: bool = False) -> Node:
        child = Node(name, *props, scope=scope)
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
    if isinstance(value, Raw):
        return b"R" + struct.pack("<I", len(value)) + bytes(value)
    if isinstance(value, str):
        data = value.encode("utf-8")
        return b"S" + struct.pack("<I", len(data)) + data
    if isinstance(value, np.ndarray):
        code = {np.dtype("<f4"): b"f", np.dtype("<f8"): b"d", np.dtype("<i8"): b"l", np.dtype("<i4"): b"i"}[value.dtype]
        return _array(code, value)
    raise TypeError(f"FBX property of type {type(value).__name__}")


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
    if node.children or node.scope or not node.props:
        out.append(_NULL_RECORD)
        position += len(_NULL_RECORD)
    out[header_at] = struct.pack("<IIIB", position, len(node.props), len(props), len(name))
    return position


def encode_file(records: Sequence[Node]) -> bytes:
    """The bytes of a binary FBX 7.4 file holding ``records`` at its top level."""
    out: list[bytes] = [_HEADER]
    position = len(_HEADER)
    for record in records:
        position = _encode(record, position, out)
    out.append(_NULL_RECORD)
    position += len(_NULL_RECORD)
    out.append(_FOOTER_ID + b"\x00" * 4)
    position += 20
    out.append(b"\x00" * (-position % 16))
    out.append(struct.pack("<I", VERSION) + b"\x00" * 120 + _FOOTER_MAGIC)
    return b"".join(out)
