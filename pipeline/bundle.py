"""The on-disk container for intermediates: one zip file of JSON metadata, .npy arrays and raw files.

Layout of a bundle file::

    bundle.json          {"format": 1, "kind": ..., "meta": {...},
                          "arrays": {name: {"dtype", "shape", "sha256"}}, "files": {name: {"size", "sha256"}}}
    arrays/<name>.npy    numpy's .npy format, read back with allow_pickle=False
    files/<name>         raw bytes (exported files)

Nothing is pickled. Writes go to a temporary file in the destination folder, are flushed to disk and
renamed into place, so a reader sees either the old file, the new one, or none; never half of one.
Readers check every member's digest and raise :class:`DamagedBundle` on any mismatch.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MocapError
from .rotations import AnyArray

__all__ = ["Bundle", "DamagedBundle", "write_bundle", "read_bundle", "read_bundle_meta", "atomic_write_bytes"]

_FORMAT = 1
_INDEX = "bundle.json"


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# Files are created the way open() would: 0666 less the umask (mkstemp's own 0600 would leave
# outputs and cache entries unreadable to the other users of a shared folder or a farm).
_FILE_MODE = 0o666 & ~_process_umask()


class DamagedBundle(MocapError):
    """A bundle file is truncated, corrupted, or not a bundle."""


@dataclass(frozen=True)
class Bundle:
    """Metadata, arrays and files of one intermediate, ready to be written or just read."""

    kind: str
    meta: Mapping[str, Any] = field(default_factory=dict)
    arrays: Mapping[str, AnyArray] = field(default_factory=dict)
    files: Mapping[str, bytes] = field(default_factory=dict)


def atomic_write_bytes(path: Path, data: bytes, *, durable: bool = True, skip_identical: bool = False) -> bool:
    """Write ``data`` to ``path`` through a temporary file renamed into place.

    ``durable`` flushes the file to disk (fsync) before the rename. ``skip_identical`` leaves an
    existing file that already holds exactly ``data`` untouched. Returns True when it wrote.
    """
    path = Path(path)
    if skip_identical:
        try:
            if path.stat().st_size == len(data) and path.read_bytes() == data:
                return False
        except OSError:
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            os.fchmod(handle.fileno(), _FILE_MODE)
            handle.write(data)
            handle.flush()
            if durable:
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return True


def _npy_bytes(array: AnyArray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


def encode_bundle(bundle: Bundle) -> bytes:
    """The bytes of a bundle file."""
    index: dict[str, Any] = {"format": _FORMAT, "kind": bundle.kind, "meta": bundle.meta, "arrays": {}, "files": {}}
    members: list[tuple[str, bytes]] = []
    for name, array in bundle.arrays.items():
        if array.dtype == object:
            raise TypeError(f"bundle array {name!r}: object arrays cannot be stored (no pickle)")
        data = _npy_bytes(array)
        index["arrays"][name] = {"dtype": array.dtype.str, "shape": list(array.shape), "sha256": hashlib.sha256(data).hexdigest()}
        members.append((f"arrays/{name}.npy", data))
    for name, data in bundle.files.items():
        index["files"][name] = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
        members.append((f"files/{name}", bytes(data)))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        archive.writestr(_INDEX, json.dumps(index, sort_keys=True, allow_nan=False))
        for name, data in members:
            archive.writestr(name, data)
    return buffer.getvalue()


def write_bundle(bundle: Bundle, path: Path) -> None:
    """Write ``bundle`` to ``path`` atomically."""
    atomic_write_bytes(path, encode_bundle(bundle))


def _open(path: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path, "r")
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise DamagedBundle(f"{path}: not a readable bundle ({exc})") from None


def _index(archive: zipfile.ZipFile, path: Path) -> dict[str, Any]:
    try:
        index = json.loads(archive.read(_INDEX))
    except (KeyError, zipfile.BadZipFile, ValueError, OSError) as exc:
        raise DamagedBundle(f"{path}: bundle index is missing or damaged ({exc})") from None
    if not isinstance(index, dict) or index.get("format") != _FORMAT:
        raise DamagedBundle(f"{path}: expected bundle format {_FORMAT}, got {index.get('format') if isinstance(index, dict) else index!r}")
    return index


_LOCAL_HEADER = struct.Struct("<4sHHHHHIIIHH")  # a zip member's local header (APPNOTE 4.3.7)
_END_RECORD = struct.Struct("<4sHHHHIIH")  # the end of central directory record (APPNOTE 4.3.16)


def _first_member_index(path: Path) -> dict[str, Any] | None:
    """The index read straight from the bundle's first member, where :func:`encode_bundle` puts
    it (stored, sizes and CRC in its local header): a cache hit then reads one small piece of
    the file instead of parsing the zip's central directory. ``None`` when the file is not laid
    out that way (the caller then reads it as any zip)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(_LOCAL_HEADER.size + len(_INDEX))
            if len(head) < _LOCAL_HEADER.size:
                return None
            magic, _, flags, method, _, _, crc, size, plain, name_len, extra_len = _LOCAL_HEADER.unpack_from(head)
            if magic != b"PK\x03\x04" or method != 0 or flags & 0x08 or size != plain or head[_LOCAL_HEADER.size:] != _INDEX.encode():
                return None
            handle.seek(_LOCAL_HEADER.size + name_len + extra_len)
            data = handle.read(size)
            # The end record must close the file where its central directory says: a cut or
            # partly written file is then a miss here too, as it is for zipfile.
            end = handle.seek(0, os.SEEK_END)
            handle.seek(max(0, end - _END_RECORD.size))
            tail = handle.read(_END_RECORD.size)
    except OSError:
        return None
    if len(tail) != _END_RECORD.size:
        return None
    magic, _, _, _, _, directory_size, directory_offset, comment = _END_RECORD.unpack(tail)
    if magic != b"PK\x05\x06" or comment != 0 or directory_offset + directory_size + _END_RECORD.size != end:
        return None
    if len(data) != size or zlib.crc32(data) != crc:
        return None
    try:
        index = json.loads(data)
    except ValueError:
        return None
    return index if isinstance(index, dict) and index.get("format") == _FORMAT else None


def read_bundle_meta(path: Path) -> tuple[str, dict[str, Any]]:
    """``(kind, meta)`` of a bundle without reading its arrays or files."""
    index = _first_member_index(Path(path))
    if index is None:
        with _open(Path(path)) as archive:
            index = _index(archive, Path(path))
    return str(index["kind"]), dict(index["meta"])


def read_bundle(path: Path, *, with_files: bool = True) -> Bundle:
    """Read and verify a bundle; raises DamagedBundle when any member fails its digest."""
    path = Path(path)
    with _open(path) as archive:
        index = _index(archive, path)
        arrays: dict[str, AnyArray] = {}
        files: dict[str, bytes] = {}
        try:
            for name, info in index["arrays"].items():
                data = archive.read(f"arrays/{name}.npy")
                if hashlib.sha256(data).hexdigest() != info["sha256"]:
                    raise DamagedBundle(f"{path}: array {name!r} fails its digest")
                array = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
                array.setflags(write=False)
                arrays[name] = array
            if with_files:
                for name, info in index["files"].items():
                    data = archive.read(f"files/{name}")
                    if len(data) != info["size"] or hashlib.sha256(data).hexdigest() != info["sha256"]:
                        raise DamagedBundle(f"{path}: file {name!r} fails its digest")
                    files[name] = data
        except (KeyError, zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise DamagedBundle(f"{path}: damaged bundle member ({exc})") from None
    return Bundle(kind=str(index["kind"]), meta=dict(index["meta"]), arrays=arrays, files=files)
