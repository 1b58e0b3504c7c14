"""Plug-in discovery: stages and converters found through entry points, validated when loaded.

Groups: ``mocap.stages`` (each entry point names a :class:`~mocap.pipeline.stage.Stage` subclass,
the entry point's name equal to the stage's ``name``) and ``mocap.converters`` (each names a
:class:`~mocap.pipeline.formats.Format`). Any installed distribution can add to either group.
A plug-in that fails to load or has the wrong shape is reported with its distribution's name.
"""

from __future__ import annotations

import functools
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

from .errors import PluginError
from .formats import Format, Reader, Writer
from .schema import check_config_class
from .stage import Stage

__all__ = [
    "stages",
    "get_stage",
    "formats",
    "get_format",
    "format_for_path",
    "readable_extensions",
    "reader_for",
    "writer_for",
]

STAGE_GROUP = "mocap.stages"
CONVERTER_GROUP = "mocap.converters"


def _origin(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) or "an unknown distribution"
    return f"entry point {ep.name!r} = {ep.value!r} of {name}"


def _load(ep: EntryPoint) -> object:
    try:
        return ep.load()
    except Exception as exc:  # a plug-in's import error must not hide behind a traceback
        raise PluginError(f"{_origin(ep)} failed to load: {type(exc).__name__}: {exc}") from None


def _validate_stage(ep: EntryPoint, obj: object) -> type[Stage[Any]]:
    if not (isinstance(obj, type) and issubclass(obj, Stage)):
        raise PluginError(f"{_origin(ep)}: expected a Stage subclass, got {obj!r}")
    for attr in ("name", "version", "Config"):
        if not hasattr(obj, attr):
            raise PluginError(f"{_origin(ep)}: stage class has no {attr!r}")
    if obj.name != ep.name:
        raise PluginError(f"{_origin(ep)}: stage name {obj.name!r} differs from its entry point name")
    if not isinstance(obj.version, str) or not obj.version:
        raise PluginError(f"{_origin(ep)}: version must be a non-empty string, got {obj.version!r}")
    try:
        check_config_class(obj.Config, obj.__name__)
    except Exception as exc:
        raise PluginError(f"{_origin(ep)}: {exc}") from None
    if getattr(obj, "__abstractmethods__", None):
        raise PluginError(f"{_origin(ep)}: stage class does not implement {sorted(obj.__abstractmethods__)}")
    return obj


def _validate_format(ep: EntryPoint, obj: object) -> Format:
    if not isinstance(obj, Format):
        raise PluginError(f"{_origin(ep)}: expected a mocap.pipeline.formats.Format, got {obj!r}")
    if obj.name != ep.name:
        raise PluginError(f"{_origin(ep)}: format name {obj.name!r} differs from its entry point name")
    if not obj.extensions or not all(e.startswith(".") and e == e.lower() for e in obj.extensions):
        raise PluginError(f"{_origin(ep)}: extensions must be lower-case and start with '.', got {obj.extensions!r}")
    if obj.read is None and obj.write is None:
        raise PluginError(f"{_origin(ep)}: a format must read, write or both")
    return obj


def _unique(group: str, kind: str) -> list[EntryPoint]:
    """The group's entry points, one per name. The same entry point seen twice (a distribution on
    sys.path twice) counts once; two that differ under one name are an error naming both, since
    one would shadow the other."""
    chosen: dict[str, EntryPoint] = {}
    for ep in entry_points(group=group):
        other = chosen.get(ep.name)
        if other is None:
            chosen[ep.name] = ep
        elif other.value != ep.value or _origin(other) != _origin(ep):
            raise PluginError(f"two plug-ins register the {kind} {ep.name!r}: {_origin(other)} and {_origin(ep)}; "
                              f"uninstall one or rename its entry point")
    return list(chosen.values())


@functools.cache
def stages() -> dict[str, type[Stage[Any]]]:
    """Every installed stage by name."""
    found = {ep.name: _validate_stage(ep, _load(ep)) for ep in _unique(STAGE_GROUP, "stage")}
    return dict(sorted(found.items()))


def get_stage(name: str) -> type[Stage[Any]]:
    """The stage class called ``name``."""
    available = stages()
    if name not in available:
        raise PluginError(f"Invalid stage {name!r}: not installed. Available stages: {sorted(available)}")
    return available[name]


@functools.cache
def formats() -> dict[str, Format]:
    """Every installed file format by name."""
    found = {ep.name: _validate_format(ep, _load(ep)) for ep in _unique(CONVERTER_GROUP, "format")}
    return dict(sorted(found.items()))


def get_format(name: str, *, for_writing: bool = False) -> Format:
    """The format called ``name`` (which must be able to write when ``for_writing``)."""
    available = formats()
    if name not in available:
        raise PluginError(f"Invalid format {name!r}. Available formats: {sorted(available)}")
    fmt = available[name]
    if for_writing and fmt.write is None:
        raise PluginError(f"format {name!r} cannot be written. Writable formats: {sorted(n for n, f in available.items() if f.write)}")
    missing = fmt.missing()
    if missing:
        raise PluginError(f"format {name!r} needs {', '.join(missing)}: {fmt.install_hint or 'pip install ' + ' '.join(missing)}")
    return fmt


def readable_extensions() -> dict[str, Format]:
    """Readable formats by extension."""
    return {ext: fmt for fmt in formats().values() if fmt.read is not None for ext in fmt.extensions}


def format_for_path(path: Path) -> Format:
    """The readable format of ``path``, by its extension."""
    ext = Path(path).suffix.lower()
    table = readable_extensions()
    if ext not in table:
        raise PluginError(f"{path}: no reader for {ext or 'files without an extension'!r}. Readable: {sorted(table)}")
    fmt = table[ext]
    missing = fmt.missing()
    if missing:
        raise PluginError(f"{path}: reading {ext} needs {', '.join(missing)}: {fmt.install_hint or 'pip install ' + ' '.join(missing)}")
    return fmt


def reader_for(path: Path) -> Reader:
    """The reader of ``path``'s format."""
    fmt = format_for_path(path)
    if fmt.read is None:  # format_for_path only returns readable formats
        raise PluginError(f"{path}: format {fmt.name!r} cannot be read")
    return fmt.read


def writer_for(name: str) -> tuple[Format, Writer]:
    """The format called ``name`` and its writer."""
    fmt = get_format(name, for_writing=True)
    if fmt.write is None:
        raise PluginError(f"format {name!r} cannot be written")
    return fmt, fmt.write
