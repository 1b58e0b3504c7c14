"""The artifacts stages hand each other, by name and Python type.

A stage names what it consumes and produces by these (``consumes = (RIG.name,)``) and reads them
typed (``RIG.of(inputs)``); the runner checks that what a stage returns under a known name has
that name's type. A plug-in may add names of its own (any registered artifact type, see
:func:`~mocap.pipeline.artifacts.register_artifact`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from .artifacts import Clips, FileSet, Report, Trace
from .errors import StageError
from .motion import Motion
from .stage import InputFile

__all__ = ["CLIPS", "FILE", "FILES", "KINDS", "MAPPING", "REFERENCE", "RIG", "SIMULATED", "SOURCE", "TRACE", "TRACKING", "Kind", "check_outputs"]

T = TypeVar("T")


@dataclass(frozen=True)
class Kind(Generic[T]):
    """An artifact's name and the Python type of its values."""

    name: str
    type: type[T]
    what: str

    def of(self, inputs: Mapping[str, Any]) -> T:
        """The artifact in a stage's ``inputs``, checked."""
        value = inputs[self.name]
        if not isinstance(value, self.type):
            raise StageError(f"artifact {self.name!r}: expected a {self.type.__name__}, got {type(value).__name__}")
        return value

    def get(self, inputs: Mapping[str, Any]) -> T | None:
        """The artifact in ``inputs``, or ``None`` when the stages before did not make it."""
        return self.of(inputs) if self.name in inputs else None


FILE = Kind("file", InputFile, "the input file, given to the first stage")
CLIPS = Kind("clips", Clips, "every clip the import stage read from the file")
SOURCE = Kind("source", Motion, "one clip as read (the runner splits the clips)")
RIG = Kind("rig", Motion, "the clip mapped onto the 18-bone rig")
MAPPING = Kind("mapping", Report, "how the map stage mapped it (report.json's \"mapping\")")
SIMULATED = Kind("simulated", Motion, "the rig motion the physics made of it")
REFERENCE = Kind("reference", Motion, "the rig motion the physics tracked, falls included")
TRACKING = Kind("tracking", Report, "what the tracking did and how well (report.json's \"tracking\")")
TRACE = Kind("trace", Trace, "the tracking's series over time")
FILES = Kind("files", FileSet, "the files written for the clip")

KINDS: dict[str, Kind[Any]] = {k.name: k for k in (FILE, CLIPS, SOURCE, RIG, MAPPING, SIMULATED, REFERENCE, TRACKING, TRACE, FILES)}


def check_outputs(stage: str, outputs: Mapping[str, Any]) -> None:
    """A stage's outputs under known names have those names' types."""
    for name, value in outputs.items():
        kind = KINDS.get(name)
        if kind is not None and not isinstance(value, kind.type):
            raise StageError(f"stage {stage!r} produced {name!r} as a {type(value).__name__}; expected a {kind.type.__name__} ({kind.what})")
