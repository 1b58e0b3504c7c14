"""The ``import`` stage: any registered reader, chosen by the input file's extension."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from mocap.pipeline.artifacts import Clips
from mocap.pipeline.errors import ConfigError, InputError, MotionError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinds import CLIPS, FILE
from mocap.pipeline.registry import format_for_path, reader_for
from mocap.pipeline.stage import Stage, StageContext

__all__ = ["ImportStage"]


@dataclass(frozen=True, kw_only=True)
class ImportConfig:
    """``[stages.import]``.

    Attributes:
        units: "auto" (detected from the skeleton's rest height), a unit ("m", "cm", "mm", "inch",
            "ft", "cmu") or a number of meters per file unit.
        up_axis: "auto", "y" or "z": the file's up axis, turned to +Y.
        fps: resampling rate for formats with free key times (glTF); 0 = from the file.
        mesh: read the skinned mesh too (FBX, glTF), for exporting the character on its own skeleton.
    """

    units: str | float = "auto"
    up_axis: Literal["auto", "y", "z"] = "auto"
    fps: float = 0.0
    mesh: bool = True

    def __post_init__(self) -> None:
        if self.fps < 0:
            raise ConfigError(f"stages.import.fps: expected 0 (from the file) or a positive rate, got {self.fps!r}")
        if isinstance(self.units, float) and not self.units > 0:
            raise ConfigError(f"stages.import.units: expected a positive number of meters per unit, got {self.units!r}")


class ImportStage(Stage[ImportConfig]):
    """Read the input file into one clip per take."""

    name = "import"
    version = "1"
    consumes = (FILE.name,)
    produces = (CLIPS.name,)
    Config = ImportConfig

    def fingerprint(self, config: ImportConfig, context: StageContext) -> Mapping[str, str]:
        fmt = format_for_path(context.input_path)
        return {"reader": f"{fmt.name}@{fmt.version}", "file_name": context.input_path.name}

    def run(self, inputs: Mapping[str, Any], config: ImportConfig, context: StageContext) -> Mapping[str, Any]:
        path = FILE.of(inputs).path
        read = reader_for(path)
        options = ReadOptions(units=config.units, up_axis=config.up_axis, fps=config.fps or None, mesh=config.mesh)
        try:
            clips = read(path, options, context.warn)
        except MotionError as exc:  # what the reader made of the file is not a valid motion: the file's fault
            raise InputError(path, str(exc)) from None
        if not clips:
            raise InputError(path, "holds no clip")
        return {CLIPS.name: Clips(tuple(clips))}
