"""mocap's engine: the motion model, rotations and kinematics, plug-in registry, config, cache,
runner and CLI. Conventions (units, frames, shapes, rig bone names): :mod:`mocap.pipeline.conventions`.

Public API::

    from mocap.pipeline import Motion, Skeleton, forward_kinematics, read_motion, write_motion
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .artifacts import Report
from .errors import ConfigError, InputError, MocapError, MotionError, PluginError, StageError, UsageError
from .formats import Format, ReadOptions, WriteOptions
from .kinematics import forward_kinematics, rest_pose, skinned_vertices, world_positions
from .mesh import SkinnedMesh
from .motion import Motion, SourceInfo
from .reporting import ClipFiles, Column, Headline, ReportPart
from .skeleton import Skeleton
from .stage import InputFile, Stage, StageContext

try:
    __version__ = version("mocap-pipeline")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

__all__ = [
    "ClipFiles",
    "Column",
    "ConfigError",
    "Format",
    "Headline",
    "InputError",
    "InputFile",
    "MocapError",
    "Motion",
    "MotionError",
    "PluginError",
    "ReadOptions",
    "Report",
    "ReportPart",
    "Skeleton",
    "SkinnedMesh",
    "SourceInfo",
    "Stage",
    "StageContext",
    "StageError",
    "UsageError",
    "WriteOptions",
    "forward_kinematics",
    "read_motion",
    "rest_pose",
    "skinned_vertices",
    "world_positions",
    "write_motion",
]


def read_motion(path: str, *, units: str | float = "auto", up_axis: str = "auto") -> list[Motion]:
    """Read every clip of a file with the registered reader for its extension."""
    from pathlib import Path

    from .registry import reader_for

    options = ReadOptions(units=units, up_axis=up_axis)  # type: ignore[arg-type]
    return reader_for(Path(path))(Path(path), options, lambda _: None)


def write_motion(motion: Motion, path: str, *, units: str = "source") -> list[str]:
    """Write ``motion`` with the writer chosen by ``path``'s extension; returns the paths written."""
    from pathlib import Path

    from .registry import formats, writer_for

    ext = Path(path).suffix.lower()
    names = [f.name for f in formats().values() if f.write is not None and ext in f.extensions]
    if not names:
        raise PluginError(f"{path}: no writer for {ext!r}")
    _, write = writer_for(names[0])
    return [str(p) for p in write(motion, Path(path), WriteOptions(units=units), lambda _: None)]
