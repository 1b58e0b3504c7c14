"""A glTF document read strictly: every value the reader takes is checked for its type and range
where it is taken, and a wrong one is an :class:`InputError` naming the file and the value's place
in the document (``animations[0].channels[3].sampler: expected an index into samplers (0 to 2),
got 7``).

:class:`Doc` holds the JSON, the GLB's binary chunk and the buffers; :class:`Value` is one value of
it and its path. Nothing a file points at is opened outside the file's own folder.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline.errors import InputError

__all__ = ["Doc", "Value", "MAX_ITEMS"]

#: The most items an accessor may hold (a hundred million: far beyond any real take or mesh).
MAX_ITEMS = 100_000_000

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALISE: dict[Any, float] = {np.int8: 127.0, np.uint8: 255.0, np.int16: 32767.0, np.uint16: 65535.0}
_MAX_BYTES = 2**53  # offsets and lengths past this are no file's
_GLB_HEADER = 12
_CHUNK_HEADER = 8


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return {dict: "an object", list: "a list", str: "a string", int: "an integer", float: "a number", type(None): "null"}.get(type(value), type(value).__name__)


def _shown(value: Any) -> str:
    text = repr(value) if not isinstance(value, (dict, list)) else _kind(value)
    return text if len(text) <= 40 else text[:37] + "..."


class Value:
    """One value of the document and its place (``where``)."""

    __slots__ = ("doc", "raw", "where")

    def __init__(self, doc: Doc, raw: Any, where: str) -> None:
        self.doc, self.raw, self.where = doc, raw, where

    def error(self, message: str) -> InputError:
        return InputError(self.doc.path, f"{self.where}: {message}")

    def _expected(self, what: str) -> InputError:
        return self.error(f"expected {what}, got {_shown(self.raw)}")

    # Containers.

    def has(self, key: str) -> bool:
        """Whether this object has member ``key`` (a null member counts as absent)."""
        return isinstance(self.raw, dict) and self.raw.get(key) is not None

    def get(self, key: str) -> Value | None:
        """Member ``key`` of this object, or ``None`` when it is absent (or null)."""
        if not isinstance(self.raw, dict):
            raise self._expected("an object")
        value = self.raw.get(key)
        return None if value is None else Value(self.doc, value, f"{self.where}.{key}" if self.where else key)

    def __getitem__(self, key: str) -> Value:
        """Member ``key`` of this object, which must be there."""
        value = self.get(key)
        if value is None:
            raise self.error(f"has no {key!r}")
        return value

    def items(self) -> list[Value]:
        if not isinstance(self.raw, list):
            raise self._expected("a list")
        return [Value(self.doc, v, f"{self.where}[{i}]") for i, v in enumerate(self.raw)]

    # Scalars.

    def integer(self, low: int = 0, high: int | None = None) -> int:
        value = self.raw
        if not isinstance(value, int) or isinstance(value, bool):
            raise self._expected("an integer")
        if value < low or (high is not None and value > high):
            bound = f"{low} or more" if high is None else f"{low} to {high}"
            raise self._expected(f"an integer from {bound}")
        return value

    def index(self, table: str) -> int:
        """An index into the document's top-level list ``table``."""
        length = len(self.doc.table(table))
        if length == 0:
            raise self.error(f"points into {table}, which the file does not have")
        value = self.raw
        if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < length:
            raise self._expected(f"an index into {table} (0 to {length - 1})")
        return value

    def number(self) -> float:
        if isinstance(self.raw, bool) or not isinstance(self.raw, (int, float)) or not math.isfinite(self.raw):
            raise self._expected("a finite number")
        return float(self.raw)

    def numbers(self, count: int) -> np.ndarray:
        """A list of ``count`` finite numbers."""
        raw = self.raw
        if not (isinstance(raw, list) and len(raw) == count and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw)):
            raise self._expected(f"a list of {count} numbers")
        values = np.array(raw, dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise self._expected(f"a list of {count} finite numbers")
        return values

    def text(self) -> str:
        if not isinstance(self.raw, str):
            raise self._expected("a string")
        return self.raw

    def choice(self, *options: str) -> str:
        if not isinstance(self.raw, str) or self.raw not in options:
            raise self._expected(" or ".join(repr(o) for o in options))
        return self.raw


class Doc:
    """The document of a ``.gltf`` or ``.glb`` file, its binary chunk and its buffers."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
        self._glb_bin: bytes | None = None
        text = self._glb(data) if data[:4] == b"glTF" else data
        try:
            raw = json.loads(text.decode("utf-8"), parse_constant=self._constant)
        except (UnicodeDecodeError, ValueError) as exc:
            raise InputError(path, f"not a glTF file: its JSON does not parse ({' '.join(str(exc).split())[:120]})") from None
        except RecursionError:
            raise InputError(path, "not a glTF file: its JSON nests too deep") from None
        self.root = Value(self, raw, "")
        if not isinstance(raw, dict):
            raise InputError(path, f"not a glTF file: its JSON is {_kind(raw)}, not an object")
        asset = self.root.get("asset")
        version = asset.get("version") if asset is not None and isinstance(asset.raw, dict) else None
        if version is None or not isinstance(version.raw, str) or version.raw.split(".")[0] != "2":
            raise InputError(path, "not a glTF 2.0 file (asset.version is not 2.x)")
        self._buffers: dict[int, bytes] = {}
        self._tables: dict[str, list[Value]] = {}

    def _constant(self, token: str) -> Any:
        raise ValueError(f"{token} is not a JSON number")

    def _glb(self, data: bytes) -> bytes:
        path = self.path
        if len(data) < _GLB_HEADER + _CHUNK_HEADER:
            raise InputError(path, f"truncated GLB: {len(data)} bytes, shorter than its header and first chunk header")
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2:
            raise InputError(path, f"GLB header: version {version}; mocap reads glTF 2.0")
        if length > len(data):
            raise InputError(path, f"GLB header: length {length} bytes, but the file has {len(data)}")
        if length < _GLB_HEADER + _CHUNK_HEADER:
            raise InputError(path, f"GLB header: length {length} bytes, too short for a chunk")
        offset = _GLB_HEADER
        chunks: dict[bytes, Any] = {}
        while offset + _CHUNK_HEADER <= length:
            size, kind = struct.unpack_from("<I4s", data, offset)
            name = kind.rstrip(b"\x00").decode("ascii") if kind.rstrip(b"\x00").isalnum() else f"0x{kind.hex()}"
            if offset + _CHUNK_HEADER + size > length:
                raise InputError(path, f"GLB chunk {name!r} at byte {offset}: length {size} runs past the end of the file ({length} bytes)")
            chunks.setdefault(kind, data[offset + _CHUNK_HEADER : offset + _CHUNK_HEADER + size])
            offset += _CHUNK_HEADER + size + (-size % 4)
        if b"JSON" not in chunks:
            raise InputError(path, "GLB without a JSON chunk")
        self._glb_bin = chunks.get(b"BIN\x00")
        return chunks[b"JSON"]

    def table(self, key: str) -> list[Value]:
        """The document's top-level list ``key`` (``nodes``, ``skins``...), empty when absent."""
        if key not in self._tables:
            value = self.root.get(key)
            self._tables[key] = [] if value is None else value.items()
        return self._tables[key]

    def entry(self, key: str, index: int) -> Value:
        return self.table(key)[index]

    def buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        entry = self.entry("buffers", index)
        declared = entry["byteLength"].integer(0, _MAX_BYTES)
        uri = entry.get("uri")
        if uri is None:
            if self._glb_bin is None:
                raise entry.error("has no uri and the file has no GLB binary chunk")
            blob = self._glb_bin
        else:
            blob = self._uri(uri)
        if len(blob) < declared:
            raise entry.error(f"holds {len(blob)} bytes, declares byteLength {declared}")
        self._buffers[index] = blob
        return blob

    def _uri(self, uri: Value) -> bytes:
        text = uri.text()
        if text.startswith("data:"):
            try:
                return base64.b64decode(text.split(",", 1)[1], validate=False)
            except (IndexError, ValueError):
                raise uri.error("a data: URI that is not base64") from None
        folder = self.path.parent.resolve()
        try:
            target = (folder / text).resolve()
        except (OSError, ValueError):
            raise uri.error(f"not a usable file name ({text[:60]!r})") from None
        if folder not in target.parents:  # nothing outside the file's own folder is read
            raise uri.error(f"points outside its folder ({text[:60]!r}); refused")
        try:
            return target.read_bytes()
        except OSError as exc:
            raise uri.error(f"cannot read {text[:60]!r}: {exc.strerror or exc}") from None

    def view_bytes(self, index: int) -> bytes:
        """The bytes of ``bufferViews[index]``."""
        view = self.entry("bufferViews", index)
        blob = self.buffer(view["buffer"].index("buffers"))
        start = view.get("byteOffset").integer(0, _MAX_BYTES) if view.has("byteOffset") else 0  # type: ignore[union-attr]
        length = view["byteLength"].integer(0, _MAX_BYTES)
        if start + length > len(blob):
            raise view.error(f"bytes {start} to {start + length} run past the end of its {len(blob)}-byte buffer")
        return blob[start : start + length]

    def accessor(self, ref: Value) -> np.ndarray:
        """The accessor ``ref`` names (an index into accessors), as float64 ``(count, width)``."""
        index = ref.index("accessors")
        acc = self.entry("accessors", index)
        component = acc["componentType"]
        if not isinstance(component.raw, int) or isinstance(component.raw, bool) or component.raw not in _COMPONENTS:
            raise component.error(f"expected a component type {sorted(_COMPONENTS)}, got {_shown(component.raw)}")
        kind = _COMPONENTS[component.raw]
        width = _WIDTH[acc["type"].choice(*_WIDTH)]
        count = acc["count"].integer(0, MAX_ITEMS)
        offset = acc.get("byteOffset").integer(0, _MAX_BYTES) if acc.has("byteOffset") else 0  # type: ignore[union-attr]
        if not acc.has("bufferView"):
            values = np.zeros((count, width))  # an accessor without a view is all zeros (sparse data is not read)
        else:
            view_index = acc["bufferView"].index("bufferViews")
            view = self.entry("bufferViews", view_index)
            data = self.view_bytes(view_index)
            item = np.dtype(kind).itemsize * width
            stride = view.get("byteStride").integer(1, 252) if view.has("byteStride") else item  # type: ignore[union-attr]
            if stride < item:
                raise view.error(f"byteStride {stride} is smaller than an item of {acc.where} ({item} bytes)")
            end = offset + stride * (count - 1) + item if count else offset
            if end > len(data):
                raise acc.error(f"{count} items from byte {offset} run past the end of its {len(data)}-byte buffer view")
            raw: np.ndarray[Any, Any] = np.ndarray((count, width), dtype=kind, buffer=data, offset=offset, strides=(stride, np.dtype(kind).itemsize))
            values = raw.astype(np.float64)
            normalized = acc.get("normalized")
            if normalized is not None and normalized.raw is True and kind in _NORMALISE:
                values = np.maximum(values / _NORMALISE[kind], -1.0)
        if not np.all(np.isfinite(values)):
            raise acc.error("holds NaN or infinite values")
        return values
