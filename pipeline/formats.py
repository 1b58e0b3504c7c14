"""File formats as a plain registry entry: what a converter plug-in provides.

A converter package exposes one :class:`Format` object through the ``mocap.converters`` entry-point
group. The registry (:mod:`mocap.pipeline.registry`) validates it when it is loaded and tells which
formats can read, which can write, and which are missing an optional backend.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from .motion import Motion

__all__ = ["BIND_POSE_TAKE", "Format", "ReadOptions", "Reader", "Warn", "WriteOptions", "Writer"]

#: Callback through which readers and writers report non-fatal problems (one line each).
Warn = Callable[[str], None]


@dataclass(frozen=True, kw_only=True)
class ReadOptions:
    """How to interpret a file's lengths, axes and timing.

    Attributes:
        units: ``"auto"`` (detect from the skeleton's rest height) or a unit name from
            :data:`~mocap.pipeline.conventions.METERS_PER_UNIT`, or a number of meters per unit.
        up_axis: ``"auto"``, ``"y"`` or ``"z"``: the file's up axis, converted to +Y on read.
        fps: resampling rate for formats with free key times (glTF); ``None`` = from the file.
        mesh: also read the skinned mesh, for formats that carry one (FBX, glTF), so that exporting onto
            the source skeleton can put the character back.
        bind_pose: the file is read for its character, not its motion: one without animation is
            accepted (one frame, its bind pose) rather than refused.
    """

    units: str | float = "auto"
    up_axis: Literal["auto", "y", "z"] = "auto"
    fps: float | None = None
    mesh: bool = True
    bind_pose: bool = False


#: The take name of the one frame a file without animation gives with ``ReadOptions.bind_pose``.
BIND_POSE_TAKE = "bind pose"


@dataclass(frozen=True, kw_only=True)
class WriteOptions:
    """How to write a motion.

    Attributes:
        units: ``"source"`` (the unit the motion was read in) or a unit name.
        up_axis: ``"source"``, ``"y"`` or ``"z"``.
    """

    units: str = "source"
    up_axis: Literal["source", "y", "z"] = "source"


#: Reads one file into one or more clips.
Reader = Callable[[Path, ReadOptions, Warn], list[Motion]]
#: Writes one clip to ``path`` (and any side files next to it); returns every path written.
Writer = Callable[[Motion, Path, WriteOptions, Warn], list[Path]]


@dataclass(frozen=True, kw_only=True)
class Format:
    """A file format mocap can read and/or write.

    Attributes:
        name: short name used in configs (``formats = ["bvh"]``).
        version: bump when the reader's or writer's output changes; part of cache keys.
        extensions: lower-case file extensions with the dot, the first is the one written.
        description: one line for ``mocap formats``.
        read: reader, or ``None`` when the format is write-only.
        write: writer, or ``None`` when the format is read-only.
        requires: import names of optional packages the format needs.
        install_hint: what to install when one of ``requires`` is missing.
    """

    name: str
    extensions: tuple[str, ...]
    version: str = "1"
    description: str = ""
    read: Reader | None = None
    write: Writer | None = None
    requires: Sequence[str] = field(default=())
    install_hint: str = ""

    def missing(self) -> list[str]:
        """The packages in ``requires`` that are not installed."""
        return [m for m in self.requires if importlib.util.find_spec(m) is None]

    @property
    def available(self) -> bool:
        return not self.missing()
