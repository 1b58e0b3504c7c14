"""Binary FBX as a tree of node records, read and written back byte for byte, for tests that edit
real files (take names, record lengths) and for the fuzzer's record-level mutations.

The format (7.x): a 27-byte header (magic, version), then node records: end offset, property count,
property bytes (32-bit fields before version 7500, 64-bit from it), a name, typed properties
(``Y C I F D L`` scalars, ``f d l i b`` arrays with a length, an encoding and a byte count,
``S R`` strings and raw bytes with a length), children, and a null record after the children.
The top-level list ends in a null record; the footer after it is kept as it is.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

__all__ = ["Prop", "Record", "FbxFile", "parse", "encode"]

_MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
_SCALAR = {b"Y": 2, b"C": 1, b"I": 4, b"F": 4, b"D": 8, b"L": 8}


@dataclass
class Prop:
    """One typed property: its type code and its bytes as stored after the code."""

    code: bytes
    raw: bytes

    @property
    def text(self) -> str | None:
        return self.raw[4:].decode("utf-8", "replace") if self.code == b"S" else None

    @staticmethod
    def string(value: str | bytes) -> Prop:
        data = value.encode("utf-8") if isinstance(value, str) else value
        return Prop(b"S", struct.pack("<I", len(data)) + data)


@dataclass
class Record:
    name: bytes
    props: list[Prop] = field(default_factory=list)
    children: list[Record] = field(default_factory=list)
    terminated: bool = False  # a null record follows the children (as the exporter wrote it)

    def walk(self):  # type: ignore[no-untyped-def]
        yield self
        for child in self.children:
            yield from child.walk()


@dataclass
class FbxFile:
    version: int
    records: list[Record]
    footer: bytes

    def walk(self):  # type: ignore[no-untyped-def]
        for record in self.records:
            yield from record.walk()


def _prop(data: bytes, at: int) -> tuple[Prop, int]:
    code = data[at : at + 1]
    at += 1
    if code in _SCALAR:
        size = _SCALAR[code]
    elif code in (b"S", b"R"):
        size = 4 + struct.unpack_from("<I", data, at)[0]
    elif code in (b"f", b"d", b"l", b"i", b"b"):
        size = 12 + struct.unpack_from("<III", data, at)[2]
    else:
        raise ValueError(f"unknown property type {code!r} at byte {at - 1}")
    if at + size > len(data):
        raise ValueError(f"property at byte {at - 1} runs past the end")
    return Prop(code, data[at : at + size]), at + size


def _record(data: bytes, at: int, wide: bool) -> tuple[Record | None, int]:
    fmt = "<QQQ" if wide else "<III"
    head = struct.calcsize(fmt)
    end, count, _ = struct.unpack_from(fmt, data, at)
    name_len = data[at + head]
    if end == 0:
        return None, at + head + 1
    name = data[at + head + 1 : at + head + 1 + name_len]
    at += head + 1 + name_len
    record = Record(name)
    for _ in range(count):
        prop, at = _prop(data, at)
        record.props.append(prop)
    while at < end:
        child, at = _record(data, at, wide)
        if child is None:
            record.terminated = True
            break
        record.children.append(child)
    return record, end


def parse(data: bytes) -> FbxFile:
    """The records of a binary FBX file (ValueError when it is not one)."""
    if not data.startswith(_MAGIC):
        raise ValueError("not binary FBX")
    version = struct.unpack_from("<I", data, 23)[0]
    wide = version >= 7500
    at = 27
    records = []
    while at < len(data):
        record, at = _record(data, at, wide)
        if record is None:
            break
        records.append(record)
    return FbxFile(version, records, data[at:])


def _encode(record: Record, offset: int, wide: bool, out: list[bytes]) -> int:
    fmt = "<QQQ" if wide else "<III"
    props = b"".join(p.code + p.raw for p in record.props)
    start = offset + struct.calcsize(fmt) + 1 + len(record.name) + len(props)
    parts: list[bytes] = []
    at = start
    for child in record.children:
        at = _encode(child, at, wide, parts)
    if record.children or record.terminated:
        null = b"\x00" * (struct.calcsize(fmt) + 1)
        parts.append(null)
        at += len(null)
    out.append(struct.pack(fmt, at, len(record.props), len(props)) + bytes([len(record.name)]) + record.name + props)
    out.extend(parts)
    return at


def encode(fbx: FbxFile) -> bytes:
    """The file's bytes, every end offset computed again."""
    wide = fbx.version >= 7500
    out = [_MAGIC + struct.pack("<I", fbx.version)]
    at = 27
    for record in fbx.records:
        at = _encode(record, at, wide, out)
    out.append(b"\x00" * (struct.calcsize("<QQQ" if wide else "<III") + 1))
    out.append(fbx.footer)
    return b"".join(out)
