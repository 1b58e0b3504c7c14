"""Deterministic mutations of real files, for the fuzzing suite.

Each case is a name, the mutated bytes and, for a ``.gltf``, the side files it keeps beside it. A
case is fixed by the source file's name and its index, so a run makes the same cases every time
and a failing case can be made again by its name alone (``Boxing_Toes.bvh#17 swap-tokens``).

Kinds: truncation, byte flips, deleted and duplicated chunks, inserted bytes (every format);
swapped tokens, numbers made NaN, infinite or huge, huge counts, deleted and duplicated lines
(text: BVH and ASCII FBX); values made huge, negative, of another type, or deleted, indices made
to point nowhere or back at their own node, elements duplicated (glTF JSON, alone or in a GLB);
chunk lengths made huge, zero or odd, chunks deleted, duplicated or swapped (GLB); records deleted
or duplicated, array and string lengths made huge, property types changed (binary FBX).
"""

from __future__ import annotations

import functools
import json
import random
import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .fbx_records import Prop, encode, parse

__all__ = ["Case", "CaseRef", "case", "cases"]

_HUGE_NUMBERS = ["nan", "-nan", "inf", "-inf", "1e309", "-1e309", "99999999999999999999", "2147483648", "-2147483649", "1e-320", "0"]
_HUGE_JSON: list[Any] = [2**31, 2**32 + 1, 2**53, 10**30, -1, -(2**31), 1e308, -1e308, 0, 0.5, 3.0, "x", "", True, None, [], {}, [0], {"a": 1}]
_NOT_JSON: list[Any] = [float("nan"), float("inf")]  # written as NaN and Infinity, as a broken exporter might


@dataclass(frozen=True)
class Case:
    """One mutated file: ``name`` names it (source, index, kind), ``suffix`` is its extension."""

    name: str
    data: bytes
    suffix: str
    companions: tuple[Path, ...] = ()  # files kept beside a .gltf (its .bin, its images)


# Byte-level mutations (every format).

def _truncate(data: bytes, rng: random.Random) -> bytes:
    points = [0, 1, 4, 12, 20, 27, 100, len(data) // 10, len(data) // 2, len(data) - 1]
    return data[: min(len(data), rng.choice(points + [rng.randrange(len(data) + 1)]))]


def _position(data: bytes, rng: random.Random) -> int:
    """Mostly in the first kilobytes (headers and hierarchies, where a change means most), else anywhere."""
    return rng.randrange(min(len(data), 4096)) if rng.random() < 0.6 else rng.randrange(len(data))


def _flip(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    for _ in range(rng.choice([1, 2, 4, 16])):
        at = _position(data, rng)
        out[at] ^= rng.randrange(1, 256)
    return bytes(out)


def _delete(data: bytes, rng: random.Random) -> bytes:
    at = _position(data, rng)
    return data[:at] + data[at + rng.choice([1, 4, 16, 256, 4096]) :]


def _duplicate(data: bytes, rng: random.Random) -> bytes:
    at = _position(data, rng)
    chunk = data[at : at + rng.choice([1, 8, 64, 1024])]
    return data[:at] + chunk * rng.choice([2, 3]) + data[at:]


def _insert(data: bytes, rng: random.Random) -> bytes:
    at = _position(data, rng)
    junk = rng.choice([b"\x00" * 8, b"\xff" * 8, bytes(rng.randrange(256) for _ in range(16)), "\u00e9\u2603".encode(), b"\r\n", b"{", b"}"])
    return data[:at] + junk + data[at:]


# Text mutations (BVH, ASCII FBX).

_TOKEN = re.compile(rb"\S+")
_NUMBER = re.compile(rb"-?\d+(\.\d+)?([eE][-+]?\d+)?")


def _tokens(data: bytes, rng: random.Random) -> list[re.Match[bytes]]:
    head = data[: 20000] if rng.random() < 0.7 else data
    return list(_TOKEN.finditer(head))


def _swap_tokens(data: bytes, rng: random.Random) -> bytes:
    tokens = _tokens(data, rng)
    if len(tokens) < 2:
        return data[::-1]
    a, b = sorted(rng.sample(tokens, 2), key=lambda m: m.start())
    return data[: a.start()] + b.group() + data[a.end() : b.start()] + a.group() + data[b.end() :]


def _bad_number(data: bytes, rng: random.Random) -> bytes:
    head = data[: 20000] if rng.random() < 0.7 else data
    numbers = list(_NUMBER.finditer(head))
    if not numbers:
        return data + b" nan"
    out = data
    for match in sorted(rng.sample(numbers, min(len(numbers), rng.choice([1, 3]))), key=lambda m: -m.start()):
        out = out[: match.start()] + rng.choice(_HUGE_NUMBERS).encode() + out[match.end() :]
    return out


def _huge_count(data: bytes, rng: random.Random) -> bytes:
    patterns = [
        (rb"Frames:\s*\d+", [b"Frames: 2147483647", b"Frames: 99999999999", b"Frames: -5", b"Frames: 0", b"Frames: nan"]),
        (rb"Frame Time:\s*\S+", [b"Frame Time: 0", b"Frame Time: -0.01", b"Frame Time: nan", b"Frame Time: 1e-300", b"Frame Time: inf"]),
        (rb"CHANNELS\s+\d+", [b"CHANNELS 9999", b"CHANNELS 0", b"CHANNELS -3", b"CHANNELS 2147483648"]),
        (rb"\*\d+", [b"*2147483647", b"*999999999999", b"*-1", b"*0"]),  # ASCII FBX array counts
    ]
    present = [(p, r) for p, r in patterns if re.search(p, data)]
    if not present:
        return _bad_number(data, rng)
    pattern, replacements = rng.choice(present)
    matches = list(re.finditer(pattern, data))
    match = rng.choice(matches)
    return data[: match.start()] + rng.choice(replacements) + data[match.end() :]


def _lines(data: bytes, rng: random.Random) -> bytes:
    lines = data.splitlines(keepends=True)
    if len(lines) < 2:
        return data + data
    window = min(len(lines), 400) if rng.random() < 0.7 else len(lines)
    at = rng.randrange(window)
    count = rng.choice([1, 1, 2, 5])
    if rng.random() < 0.5:
        del lines[at : at + count]
    else:
        lines[at:at] = lines[at : at + count] * rng.choice([1, 2])
    return b"".join(lines)


# JSON mutations (glTF, and the JSON chunk of a GLB).

def _json_paths(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    yield path, node
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _json_paths(value, (*path, key))
    elif isinstance(node, list):
        for index, value in enumerate(node[:64]):
            yield from _json_paths(value, (*path, index))


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> None:
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _mutate_json(doc: Any, rng: random.Random) -> Any:
    paths = [p for p, _ in _json_paths(doc) if p]
    if not paths:
        return []
    interesting = [p for p in paths if str(p[-1]) in ("count", "byteLength", "byteOffset", "byteStride", "bufferView", "accessor", "input",
                                                        "output", "node", "skin", "mesh", "joints", "children", "inverseBindMatrices",
                                                        "sampler", "type", "componentType", "scene", "nodes", "matrix", "rotation",
                                                        "translation", "scale", "uri", "interpolation", "path", "version", "name")]
    path = rng.choice(interesting if interesting and rng.random() < 0.7 else paths)
    action = rng.random()
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if action < 0.15 and isinstance(parent, dict):
        del parent[path[-1]]
    elif action < 0.25 and isinstance(parent, list):
        parent.insert(path[-1], parent[path[-1]])
    elif action < 0.35 and str(path[-1]) in ("children", "joints", "nodes") or (len(path) >= 2 and path[-2] == "children"):
        # an index back at its own node, or at a node that holds this one: a cycle
        node_index = path[1] if len(path) > 1 and path[0] == "nodes" and isinstance(path[1], int) else 0
        _set(doc, path, [node_index, node_index] if str(path[-1]) in ("children", "joints", "nodes") else node_index)
    else:
        _set(doc, path, rng.choice(_NOT_JSON if rng.random() < 0.1 else _HUGE_JSON))
    return doc


def _gltf_json(text: bytes, rng: random.Random) -> bytes:
    try:
        doc = json.loads(text)
    except ValueError:
        return _flip(text, rng)
    for _ in range(rng.choice([1, 1, 2, 3])):
        doc = _mutate_json(doc, rng)
    return json.dumps(doc).encode()  # NaN and Infinity are written as such: not JSON, as a broken exporter might


# GLB containers.

def _glb_chunks(data: bytes) -> tuple[list[tuple[bytes, bytes]], int]:
    chunks, offset = [], 12
    while offset + 8 <= len(data):
        size, kind = struct.unpack_from("<I4s", data, offset)
        chunks.append((kind, data[offset + 8 : offset + 8 + size]))
        offset += 8 + size
    return chunks, struct.unpack_from("<I", data, 4)[0]


def _glb_pack(chunks: list[tuple[bytes, bytes]], *, lengths: dict[int, int] | None = None, total: int | None = None, version: int = 2) -> bytes:
    body = b""
    for k, (kind, content) in enumerate(chunks):
        body += struct.pack("<I4s", (lengths or {}).get(k, len(content)), kind) + content
    return struct.pack("<4sII", b"glTF", version, 12 + len(body) if total is None else total) + body


def _glb(data: bytes, rng: random.Random) -> bytes:
    chunks, _ = _glb_chunks(data)
    choice = rng.random()
    if choice < 0.45 and chunks and chunks[0][0] == b"JSON":
        text = _gltf_json(chunks[0][1], rng)
        text += b" " * (-len(text) % 4)
        return _glb_pack([(b"JSON", text), *chunks[1:]])
    if choice < 0.65:
        k = rng.randrange(len(chunks))
        return _glb_pack(chunks, lengths={k: rng.choice([0, 1, 3, 2**31 - 1, 2**32 - 1, len(chunks[k][1]) + 4, len(chunks[k][1]) - 4])})
    if choice < 0.75:
        return _glb_pack(chunks, total=rng.choice([0, 12, 2**32 - 1, len(data) + 100, len(data) - 8]))
    if choice < 0.8:
        return _glb_pack(chunks, version=rng.choice([1, 3, 0]))
    if choice < 0.9 and len(chunks) > 1:
        return _glb_pack(chunks[::-1] if rng.random() < 0.5 else [chunks[0], chunks[0], *chunks[1:]])
    return _glb_pack([c for c in chunks if c[0] != rng.choice([b"JSON", b"BIN\x00"])] or chunks[:1])


# Binary FBX records.

def _fbx(data: bytes, rng: random.Random) -> bytes:
    try:
        fbx = parse(data)
    except (ValueError, struct.error, IndexError):
        return _flip(data, rng)
    records = list(fbx.walk())
    choice = rng.random()
    if choice < 0.2:  # a record deleted, with all it holds
        victim = rng.choice(records[1:] or records)
        for record in [*fbx.records, *records]:
            if victim in record.children:
                record.children.remove(victim)
                break
        else:
            if victim in fbx.records:
                fbx.records.remove(victim)
    elif choice < 0.35:  # a record duplicated beside itself
        for record in rng.sample(records, min(len(records), 40)):
            if record.children:
                child = rng.choice(record.children)
                record.children.insert(record.children.index(child), child)
                break
    elif choice < 0.6:  # an array or string length made huge (or its data cut)
        props = [(r, k) for r in records for k, p in enumerate(r.props) if p.code in b"fdlibSR"]
        if props:
            record, k = rng.choice(props)
            prop = record.props[k]
            huge = rng.choice([2**31 - 1, 2**32 - 1, 2**30, len(prop.raw) * 1000 + 7])
            if prop.code in b"SR":
                record.props[k] = Prop(prop.code, struct.pack("<I", huge) + prop.raw[4:])
            elif rng.random() < 0.5:
                count, encoding, size = struct.unpack_from("<III", prop.raw)
                record.props[k] = Prop(prop.code, struct.pack("<III", huge, encoding, size) + prop.raw[12:])
            else:
                record.props[k] = Prop(prop.code, prop.raw[: max(12, len(prop.raw) // 2)])
    elif choice < 0.75:  # a property of another type
        props = [(r, k) for r in records for k in range(len(r.props))]
        if props:
            record, k = rng.choice(props)
            code = rng.choice([b"I", b"D", b"L", b"S", b"C", b"d", b"i"])
            record.props[k] = Prop(code, {b"I": b"\xff\xff\xff\x7f", b"D": struct.pack("<d", float("nan")), b"L": b"\xff" * 8,
                                          b"S": b"\x00\x00\x00\x00", b"C": b"\x01", b"d": struct.pack("<III", 3, 0, 24) + b"\x00" * 24,
                                          b"i": struct.pack("<III", 5, 0, 20) + b"\x00" * 20}[code])
    elif choice < 0.85:
        fbx.version = rng.choice([6100, 7100, 7300, 7500, 9999, 0])
    else:  # numbers made NaN or huge inside arrays and properties
        props = [(r, k) for r in records for k, p in enumerate(r.props) if p.code in (b"D", b"d", b"F", b"f")]
        if props:
            for record, k in rng.sample(props, min(len(props), rng.choice([1, 8, 64]))):
                prop = record.props[k]
                value = rng.choice([float("nan"), float("inf"), -1e308, 1e38])
                if prop.code == b"D":
                    record.props[k] = Prop(b"D", struct.pack("<d", value))
                elif prop.code == b"F":
                    record.props[k] = Prop(b"F", struct.pack("<f", value if abs(value) < 3e38 else float("inf")))
                elif struct.unpack_from("<III", prop.raw)[1] == 0:  # uncompressed arrays only
                    count = struct.unpack_from("<I", prop.raw)[0]
                    width = 8 if prop.code == b"d" else 4
                    raw = bytearray(prop.raw)
                    if count:
                        at = 12 + width * rng.randrange(count)
                        raw[at : at + width] = struct.pack("<d" if width == 8 else "<f", value if width == 8 or abs(value) < 3e38 else float("inf"))
                    record.props[k] = Prop(prop.code, bytes(raw))
    try:
        return encode(fbx)
    except (struct.error, ValueError):
        return _flip(data, rng)


Mutator = Callable[[bytes, random.Random], bytes]

_BYTES: list[tuple[str, Mutator]] = [("truncate", _truncate), ("flip", _flip), ("delete", _delete), ("duplicate", _duplicate), ("insert", _insert)]
_TEXT: list[tuple[str, Mutator]] = [("swap-tokens", _swap_tokens), ("bad-number", _bad_number), ("huge-count", _huge_count), ("lines", _lines)]


def _mutators(path: Path, data: bytes) -> list[tuple[str, Mutator]]:
    suffix = path.suffix.lower()
    if suffix == ".gltf":
        return [*_BYTES, *[("json", _gltf_json)] * 6]
    if suffix == ".glb":
        return [*_BYTES, *[("glb", _glb)] * 6]
    if suffix == ".fbx" and data.startswith(b"Kaydara FBX Binary"):
        return [*_BYTES, *[("fbx-records", _fbx)] * 6]
    return [*_BYTES, *_TEXT * 2]


@dataclass(frozen=True)
class CaseRef:
    """A case by its source file and index: cheap to hold by the thousand, made when needed."""

    path: Path
    index: int


@functools.lru_cache(maxsize=4)
def _source(path: Path) -> bytes:
    return path.read_bytes()


def case(ref: CaseRef) -> Case:
    """The mutation ``ref`` names, the same one every time."""
    path, index = ref.path, ref.index
    data = _source(path)
    mutators = _mutators(path, data)
    companions = tuple(p for p in path.parent.iterdir() if p != path and p.is_file()) if path.suffix.lower() == ".gltf" else ()
    rng = random.Random(f"{path.name}#{index}")
    kind, mutate = mutators[index % len(mutators)]
    mutated = mutate(data, rng)
    if rng.random() < 0.15:  # now and then a second mutation on top of the first
        mutated = rng.choice(_BYTES)[1](mutated, rng) if mutated else mutated
    return Case(name=f"{path.name}#{index} {kind}", data=mutated, suffix=path.suffix.lower(), companions=companions)


def cases(path: Path, count: int) -> list[CaseRef]:
    """The first ``count`` cases of the file at ``path``."""
    return [CaseRef(Path(path), index) for index in range(count)]
