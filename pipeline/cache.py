"""Content-addressed cache of stage outputs.

A stage's key is the SHA-256 of (stage name, stage version, canonical config, the keys of its input
artifacts); the ``import`` stage's input key is the content hash of the file it reads. An entry is one
bundle file at ``<root>/<key[:2]>/<key>.mcb``, written to a temporary file in the same folder and
renamed into place, so a killed worker never leaves half an entry and two workers writing the same
key leave one whole entry. A damaged entry reads as a miss and is removed. Loading an entry touches
its modification time, which ``gc`` uses as "last used".
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bundle import Bundle, DamagedBundle, atomic_write_bytes, read_bundle, read_bundle_meta, write_bundle
from .errors import CacheError

__all__ = ["Cache", "CacheInfo", "default_cache_dir", "stage_key", "file_digest"]

_SUFFIX = ".mcb"


def default_cache_dir() -> Path:
    """``$MOCAP_CACHE_DIR``, else ``$XDG_CACHE_HOME/mocap``, else ``~/.cache/mocap``."""
    if os.environ.get("MOCAP_CACHE_DIR"):
        return Path(os.environ["MOCAP_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "mocap"


def stage_key(name: str, version: str, config: Mapping[str, Any], inputs: Mapping[str, str]) -> str:
    """The cache key of one stage run (hex SHA-256)."""
    payload = json.dumps(
        {"stage": name, "version": version, "config": config, "inputs": dict(sorted(inputs.items()))},
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=False,
    )
    return hashlib.sha256(payload.encode("utf-8")).hexdigest()


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class CacheInfo:
    root: str
    entries: int
    bytes: int


class Cache:
    """A cache folder, or a disabled cache when ``root`` is None."""

    def __init__(self, root: Path | None) -> None:
        self.root = None if root is None else Path(root).expanduser().resolve()
        self.misses_damaged: list[str] = []

    @property
    def enabled(self) -> bool:
        return self.root is not None

    def _path(self, key: str) -> Path:
        if self.root is None:
            raise CacheError("the cache is disabled")
        return self.root / key[:2] / f"{key}{_SUFFIX}"

    def _ensure_root(self) -> Path:
        if self.root is None:
            raise CacheError("the cache is disabled")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CacheError(f"{self.root}: cannot create the cache folder ({exc.strerror or exc})") from None
        return self.root

    def digest(self, path: Path) -> str:
        """SHA-256 of a file's bytes, remembered by (path, size, mtime, inode) so that an unchanged
        input is not read again on a rerun. Without a cache folder it is always computed."""
        path = Path(path)
        stat = path.stat()
        if self.root is None:
            return file_digest(path)
        resolved = str(path.resolve())
        ident = [resolved, stat.st_size, stat.st_mtime_ns, stat.st_ino]
        record = self.root / "digests" / f"{hashlib.sha256(resolved.encode()).hexdigest()}.json"
        try:
            saved = json.loads(record.read_bytes())
            if saved["ident"] == ident:
                return str(saved["sha256"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
        value = file_digest(path)
        try:
            self._ensure_root()
            atomic_write_bytes(record, json.dumps({"ident": ident, "sha256": value}).encode(), durable=False)
        except (OSError, CacheError):
            pass  # remembering is an optimisation only
        return value

    def contains(self, key: str) -> bool:
        return self.root is not None and self._path(key).is_file()

    def load(self, key: str) -> Bundle | None:
        """The entry for ``key``, or None when missing or damaged (a damaged entry is removed)."""
        if self.root is None:
            return None
        path = self._path(key)
        try:
            bundle = read_bundle(path)
        except FileNotFoundError:
            return None
        except DamagedBundle:
            self.misses_damaged.append(key)
            self._discard(path)
            return None
        self._touch(path)
        return bundle

    def load_meta(self, key: str) -> dict[str, Any] | None:
        """Only the JSON metadata of an entry (cheap), or None."""
        if self.root is None:
            return None
        path = self._path(key)
        try:
            return read_bundle_meta(path)[1]
        except (FileNotFoundError, DamagedBundle):
            return None

    def store(self, key: str, bundle: Bundle) -> None:
        if self.root is None:
            return
        self._ensure_root()
        try:
            write_bundle(bundle, self._path(key))
        except OSError as exc:
            raise CacheError(f"{self.root}: cannot write a cache entry ({exc.strerror or exc})") from None

    def _touch(self, path: Path) -> None:
        try:
            os.utime(path)
        except OSError:
            pass

    def _discard(self, path: Path) -> None:
        try:
            path.unlink()
        except OSError:
            pass

    def _entries(self) -> Iterator[os.DirEntry[str]]:
        if self.root is None or not self.root.is_dir():
            return
        for shard in os.scandir(self.root):
            if shard.is_dir() and len(shard.name) == 2:
                for entry in os.scandir(shard.path):
                    if entry.is_file():
                        yield entry

    def _digest_records(self) -> Iterator[os.DirEntry[str]]:
        folder = None if self.root is None else self.root / "digests"
        if folder is not None and folder.is_dir():
            yield from (e for e in os.scandir(folder) if e.is_file())

    def info(self) -> CacheInfo:
        entries = [e for e in self._entries() if e.name.endswith(_SUFFIX)]
        return CacheInfo(root=str(self.root), entries=len(entries), bytes=sum(e.stat().st_size for e in entries))

    def clear(self) -> int:
        """Remove every entry (and the remembered input digests); returns how many entries went."""
        removed = 0
        for entry in list(self._entries()) + list(self._digest_records()):
            self._discard(Path(entry.path))
            removed += entry.name.endswith(_SUFFIX)
        return removed

    def gc(self, *, max_bytes: int | None = None, stale_tmp_s: float = 3600.0) -> tuple[int, int]:
        """Remove stray temporary files older than ``stale_tmp_s``, then least-recently-used entries
        until the cache holds at most ``max_bytes``. Returns (entries removed, bytes freed).

        Entries used in the last minute are kept even over the limit, so running jobs keep theirs.
        """
        now = time.time()
        removed = freed = 0
        entries = []
        for entry in list(self._entries()):
            stat = entry.stat()
            if not entry.name.endswith(_SUFFIX):
                if now - stat.st_mtime > stale_tmp_s:
                    self._discard(Path(entry.path))
                continue
            entries.append((stat.st_mtime, stat.st_size, entry.path))
        if max_bytes is not None:
            total = sum(size for _, size, _ in entries)
            for mtime, size, path in sorted(entries):
                if total <= max_bytes:
                    break
                if now - mtime < 60.0:
                    continue
                self._discard(Path(path))
                total -= size
                removed += 1
                freed += size
        return removed, freed
