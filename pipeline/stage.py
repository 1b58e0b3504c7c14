"""The stage contract: what a plug-in stage is and what it is given.

A stage is a small class::

    class Smooth(Stage):
        name = "smooth"                 # as listed in [pipeline] stages and [stages.smooth]
        version = "1"                   # bump when outputs change for the same inputs and config
        consumes = ("source",)          # artifact names it reads
        produces = ("source",)          # artifact names it returns (may replace what it read)

        @dataclass(frozen=True, kw_only=True)
        class Config:                   # every field has a default; unknown keys are rejected
            window: int = 5

        def run(self, inputs, config, context):
            return {"source": smoothed(inputs["source"], config.window)}

registered under the ``mocap.stages`` entry-point group of its distribution::

    [project.entry-points."mocap.stages"]
    smooth = "my_package.smooth:Smooth"

Artifacts are named (:mod:`~mocap.pipeline.kinds` has the built-in names with their types):
``file`` (:class:`InputFile`, given to the first stage), ``clips`` (the import stage's clips, split
by the runner into one ``source`` motion per clip), ``source`` (the clip as read), ``rig`` (the clip
on the 18-bone rig, from ``map``), ``mapping`` (its report of how it was mapped; the map stage
also hands the export stage a typed ``clip_mapping`` of its own kind), ``simulated`` (the rig motion
the physics made, from ``track``, with ``tracking``, ``trace`` and ``reference``), ``files`` (from
``export``). Return values must be registered artifact types
(:func:`~mocap.pipeline.artifacts.register_artifact`), so the cache can store them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from .assets import Asset
from .reporting import ClipFiles, Column, Description, Headline, ReportPart

__all__ = ["Stage", "StageContext", "InputFile"]

#: A stage's config type: ``class Smooth(Stage[SmoothConfig])`` types its methods' ``config``.
ConfigT = TypeVar("ConfigT")


@dataclass(frozen=True)
class InputFile:
    """The input file of a clip: its path and content digest (SHA-256)."""

    path: Path
    digest: str


@dataclass(frozen=True, kw_only=True)
class StageContext:
    """What the runner gives a stage besides its inputs and config.

    Attributes:
        clip: the clip's output name.
        input_path: the input file the clip came from.
        seed: ``pipeline.seed``.
        seed_key: the stage's cache key (hex); with ``seed`` it seeds :attr:`rng`.
        warn: report a non-fatal problem (one line); it lands in report.json and on the console.
        progress: report progress of long work, ``progress(done, total)``.
    """

    clip: str
    input_path: Path
    warn: Callable[[str], None]
    progress: Callable[[int, int], None] = lambda done, total: None
    seed: int = 0
    seed_key: str = "0"

    @cached_property
    def rng(self) -> np.random.Generator:
        """The stage's own random generator, seeded from ``pipeline.seed`` and the stage key, so a
        rerun draws the same numbers. Stages never use global random state."""
        return np.random.default_rng([self.seed, int(self.seed_key[:16] or "0", 16)])


class Stage(ABC, Generic[ConfigT]):
    """Base class of every pipeline stage (see the module docstring)."""

    name: ClassVar[str]
    version: ClassVar[str]
    consumes: ClassVar[tuple[str, ...]] = ()
    produces: ClassVar[tuple[str, ...]] = ()
    Config: ClassVar[type]
    #: index.html's columns for this stage's headline values (:mod:`~mocap.pipeline.reporting`).
    columns: ClassVar[tuple[Column, ...]] = ()

    def inputs_for(self, config: ConfigT, available: Mapping[str, Any]) -> tuple[str, ...]:
        """Names of the artifacts this run reads, among ``available`` (default: ``consumes``).

        Stages whose inputs depend on their config (export's ``skeleton``) override this; only the
        named artifacts enter the cache key and are loaded.
        """
        return tuple(n for n in self.consumes if n in available)

    def assets(self, config: ConfigT) -> Mapping[str, Asset]:
        """Every file this run reads besides its input artifacts, by the setting that names it
        (``{"stages.track.rig": Path("myrig.toml")}``; packaged presets too). Their content hashes
        enter the cache key (:mod:`~mocap.pipeline.assets`), so an edited file is recomputed.
        Default: none."""
        return {}

    def prepare(self, config: ConfigT) -> None:  # noqa: B027 (an optional hook: most stages share nothing)
        """Load what every clip of a batch shares (export's target character), once per process,
        before its clips run: each clip runs in a forked child (:mod:`~mocap.pipeline.isolation`),
        which inherits what the process holds. A stage keeps it in a per-process memo that ``run``
        reads too, so ``run`` works without it. Raise a :class:`~mocap.pipeline.errors.ConfigError`
        when the shared thing is unusable: no clip could succeed. Default: nothing."""

    def headline(self, reports: Mapping[str, Any]) -> Headline:
        """A clip's headline figures from this stage's reports (``reports``: the clip's, by
        artifact name), for summary.json, index.html and the log. Default: none."""
        return Headline()

    def report_part(self, reports: Mapping[str, Any], clip: ClipFiles) -> ReportPart:
        """What this stage adds to the clip's report.html (see :mod:`~mocap.pipeline.reporting`).
        Default: nothing."""
        return ReportPart()

    def describe(self, motion: Any, *, save_to: Path | None = None) -> Description | None:
        """What this stage makes of a file's first clip, for ``mocap inspect``; ``save_to``: a file
        the user asked for what it made (the map stage: its mapping as an editable preset, with
        ``--save-mapping``). Default: nothing."""
        return None

    def fingerprint(self, config: ConfigT, context: StageContext) -> Mapping[str, str]:
        """Extra facts that change this stage's output and so belong in its cache key (default none).

        The import stage gives its reader's name and version; export its writers' and the clip name.
        """
        return {}

    @abstractmethod
    def run(self, inputs: Mapping[str, Any], config: ConfigT, context: StageContext) -> Mapping[str, Any]:
        """Compute this stage's outputs (named artifacts) from its inputs."""
