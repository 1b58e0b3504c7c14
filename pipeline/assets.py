"""Files a stage reads besides its input artifacts (rig presets and rig files, mapping presets and
mapping files, reference motions): their content hashes enter the stage's cache key.

A stage names them in :meth:`~mocap.pipeline.stage.Stage.assets`; the runner hashes each one's
bytes. A file a setting names and the packaged presets alike, so an edited rig file, or a
package upgrade that changed a preset, is recomputed, never served from an entry made with the
old content. Hashes are remembered per process by (path, size, modification time, inode), so an
unchanged file is read once however many clips use it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from .errors import ConfigError

__all__ = ["Asset", "asset_digest", "digests", "packaged", "packaged_folder"]

#: A file on disk, or a packaged resource.
Asset = Path | Traversable

_DIGESTS: dict[tuple[str, int, int, int], str] = {}


def packaged(relative: str) -> Traversable:
    """A file shipped in ``mocap.configs`` (``"rig/paper18.toml"``)."""
    return resources.files("mocap.configs").joinpath(relative)


def packaged_folder(relative: str, suffix: str) -> list[Traversable]:
    """Every file of a ``mocap.configs`` folder whose name ends in ``suffix``, sorted by name."""
    folder = resources.files("mocap.configs").joinpath(relative)
    return sorted((p for p in folder.iterdir() if p.name.endswith(suffix)), key=lambda p: p.name)


def asset_digest(asset: Asset, *, setting: str = "") -> str:
    """SHA-256 of an asset's bytes. ``setting`` names the config key that named it, for the error
    when it cannot be read."""
    where = f"{setting}: " if setting else ""
    try:
        path = os.fspath(asset)  # type: ignore[arg-type]  # a Traversable may be a path or not
    except TypeError:  # a resource inside a zip or another loader: read it every time
        return hashlib.sha256(asset.read_bytes()).hexdigest()
    try:
        stat = os.stat(path)
    except OSError as exc:
        raise ConfigError(f"{where}{path}: cannot read ({exc.strerror or exc})") from None
    ident = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns, stat.st_ino)
    known = _DIGESTS.get(ident)
    if known is None:
        digest = hashlib.sha256()
        try:
            with open(path, "rb") as handle:
                for block in iter(lambda: handle.read(1 << 20), b""):
                    digest.update(block)
        except OSError as exc:
            raise ConfigError(f"{where}{path}: cannot read ({exc.strerror or exc})") from None
        known = _DIGESTS[ident] = digest.hexdigest()
    return known


def digests(assets: Iterable[tuple[str, Asset]]) -> dict[str, str]:
    """``{name: digest}`` of named assets (see :func:`asset_digest`)."""
    return {name: asset_digest(asset, setting=name) for name, asset in assets}
