"""The ``export`` stage: write the clip with every configured writer."""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.pipeline.artifacts import FileSet
from mocap.pipeline.assets import Asset
from mocap.pipeline.errors import ConfigError, MocapError, PluginError
from mocap.pipeline.formats import WriteOptions
from mocap.pipeline.kinds import FILES, RIG, SIMULATED, SOURCE
from mocap.pipeline.motion import Motion
from mocap.pipeline.registry import get_format, writer_for
from mocap.pipeline.stage import Stage, StageContext
from mocap.stages.handoffs import CLIP_MAPPING, ClipMapping

__all__ = ["ExportStage"]


@dataclass(frozen=True, kw_only=True)
class ExportConfig:
    """``[stages.export]``.

    Attributes:
        formats: writer names (``mocap plugins`` lists them).
        skeleton: "rig" (the 18-bone rig motion, when a ``map`` stage made one), "source" (the
            input's own skeleton: a rig motion, such as the physics result, is mapped back onto
            it) or "target" (the character of ``target``, with its mesh). Without ``map`` in the
            pipeline "rig" and "source" mean the imported skeleton.
        target: with ``skeleton = "target"``, the character file (FBX, glTF/GLB/VRM, BVH; with or
            without mesh and animation; see :mod:`mocap.stages.map.character`). Relative paths
            are from the working folder.
        root_motion: "keep" (the hips travel) or "in_place" (the horizontal travel is taken off
            the hips, and put on the target's root bone above them where it has one).
        hands: on the target, "directions" (its arms point as the rig's) or "positions" (its
            wrists where the rig's are from the middle of its shoulders, scaled by arm length:
            hands that meet still meet).
        units: "source" (the unit the input, or the target, was read in; meters for the rig) or a
            unit name.
        up_axis: "source", "y" or "z".
    """

    formats: tuple[str, ...] = ("bvh",)
    skeleton: Literal["rig", "source", "target"] = "rig"
    target: str = ""
    root_motion: Literal["keep", "in_place"] = "keep"
    hands: Literal["directions", "positions"] = "directions"
    units: str = "source"
    up_axis: Literal["source", "y", "z"] = "source"

    def __post_init__(self) -> None:
        if self.skeleton == "target" and not self.target:
            raise ConfigError('stages.export.skeleton: "target" needs stages.export.target, the character file to put the motion on')
        if self.target and self.skeleton != "target":
            raise ConfigError(f'stages.export.target: is set, but stages.export.skeleton is {self.skeleton!r}; expected "target"')
        if not self.formats:
            raise ConfigError("stages.export.formats: expected at least one format, got an empty list")
        if len(set(self.formats)) != len(self.formats):
            raise ConfigError(f"stages.export.formats: a format is listed twice in {list(self.formats)}")
        for name in self.formats:
            try:
                get_format(name, for_writing=True)
            except PluginError as exc:
                raise ConfigError(f"stages.export.formats: {exc}") from None


class ExportStage(Stage[ExportConfig]):
    """Write the clip as files named ``<clip>.<ext>``."""

    name = "export"
    version = "3"  # 2: the simulated motion is read as "simulated", the mapped one as "rig"; 3: the map stage's typed clip_mapping, not its report
    consumes = (SIMULATED.name, RIG.name, SOURCE.name, CLIP_MAPPING.name)
    produces = (FILES.name,)
    Config = ExportConfig

    def inputs_for(self, config: ExportConfig, available: Mapping[str, Any]) -> tuple[str, ...]:
        """The rig motion (the simulated one when the physics ran, else the mapped one), with what
        ``skeleton`` needs besides."""
        motion = SIMULATED.name if SIMULATED.name in available else RIG.name
        if config.skeleton == "target":
            return (motion, CLIP_MAPPING.name)
        if config.skeleton == "rig" and motion in available:
            return (motion,)
        if config.skeleton == "source" and motion in available and CLIP_MAPPING.name in available:
            return (motion, SOURCE.name, CLIP_MAPPING.name)
        return (SOURCE.name,)

    def prepare(self, config: ExportConfig) -> None:
        """Read and map the target character, once per process: a batch's clips share it. (It is
        mapped onto the default rig here; with another ``stages.map.rig``, each clip maps it.)"""
        if config.skeleton == "target":
            from mocap.stages.map import load_character

            try:
                load_character(Path(config.target))
            except MocapError as exc:
                raise ConfigError(f"stages.export.target: {' '.join(str(exc).split())}") from None

    def assets(self, config: ExportConfig) -> Mapping[str, Asset]:
        """The target character, when there is one."""
        return {"stages.export.target": Path(config.target)} if config.target else {}

    def fingerprint(self, config: ExportConfig, context: StageContext) -> Mapping[str, str]:
        writers = ",".join(f"{n}@{get_format(n).version}" for n in config.formats)
        return {"writers": writers, "clip": context.clip}

    def run(self, inputs: Mapping[str, Any], config: ExportConfig, context: StageContext) -> Mapping[str, Any]:
        rig = SIMULATED.get(inputs) or RIG.get(inputs)
        mapping = CLIP_MAPPING.get(inputs)
        if config.skeleton == "target" and rig is not None and mapping is not None:
            motion = _onto_target(rig, Path(config.target), mapping, config)
        elif rig is not None and mapping is not None:
            motion = _back_onto_source(rig, SOURCE.of(inputs), mapping)
        else:
            motion = rig if rig is not None else SOURCE.of(inputs)
        if config.root_motion == "in_place" and config.skeleton != "target":
            motion = _in_place(motion)
        options = WriteOptions(units=config.units, up_axis=config.up_axis)
        files: dict[str, bytes] = {}
        with tempfile.TemporaryDirectory(prefix="mocap-export-") as tmp:
            for name in config.formats:
                fmt, write = writer_for(name)
                target = Path(tmp) / f"{context.clip}{fmt.extensions[0]}"
                for written in write(motion, target, options, context.warn):
                    files[written.name] = written.read_bytes()
        return {FILES.name: FileSet(files)}


def _onto_target(rig_motion: Motion, path: Path, mapping: ClipMapping, config: ExportConfig) -> Motion:
    """The rig motion on the target character (read and mapped once per process)."""
    from mocap.stages.map import load_character, onto_character

    return onto_character(rig_motion, load_character(path, mapping.rig), root_motion=config.root_motion, hands=config.hands)


def _in_place(motion: Motion) -> Motion:
    """The motion with its root joint's horizontal travel removed (it stays where it starts)."""
    root = np.array(motion.root_translation_m)
    root[:, [0, 2]] = root[:1, [0, 2]]
    return motion.replace(root_translation_m=root)


def _back_onto_source(rig_motion: Motion, source: Motion, mapping: ClipMapping) -> Motion:
    """The rig motion put back onto the source skeleton, frames aligned as the map stage left them."""
    from mocap.pipeline.rig import load_rig
    from mocap.stages.map import to_source

    if mapping.dropped_leading_frames:
        source = source.frames(mapping.dropped_leading_frames)
    return to_source(rig_motion, source, mapping.for_skeleton(source.skeleton), load_rig(mapping.rig), scale_to_source=mapping.scale_to_source,
                     reference=mapping.reference)
