"""The ``map`` stage: any humanoid skeleton onto the 18-bone rig.

Modules: :mod:`.names` (name normalisation), :mod:`.mapping` (presets in ``configs/mappings``,
their scores, the :class:`~.mapping.Mapping` they give), :mod:`.topology` (mapping by shape, and
the refusal of non-humanoids), :mod:`.retarget` (the motion onto the rig from world bone
directions), :mod:`.measures` (how faithful the result is). Consumes ``source``, produces ``rig``
and the ``mapping`` report.
"""

from __future__ import annotations

from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.pipeline.artifacts import Report
from mocap.pipeline.kinematics import world_positions
from mocap.pipeline.conventions import RIG_BONES
from mocap.pipeline.errors import ConfigError, MocapError, StageError
from mocap.pipeline.motion import Motion
from mocap.pipeline.assets import Asset, packaged
from mocap.pipeline.rig import load_rig, rig_assets
from mocap.pipeline.skeleton import Skeleton
from mocap.pipeline.stage import Stage, StageContext

from .mapping import Mapping, best_preset, load_preset, mapping_toml, preset_names, resolve
from .back import to_source
from .mapping import finish
from .measures import mapping_measures
from .retarget import retarget
from .topology import map_by_topology

__all__ = ["MapConfig", "MapStage", "Mapping", "detect_mapping", "mapping_from_report", "mapping_toml", "preset_names", "to_source"]


@dataclass(frozen=True, kw_only=True)
class MapConfig:
    """``[stages.map]``.

    Attributes:
        preset: "auto" (score every preset, else map by topology), "topology", or a preset name
            from ``configs/mappings`` (``mocap plugins`` lists them).
        mapping_file: a mapping TOML of your own (the format of ``configs/mappings``); overrides
            ``preset``. Relative paths are from the working folder.
        scale: "rig" keeps the rig's Table I size (what the physics stage simulates); "source"
            scales the rig to the source's leg length.
        rig: the rig preset or TOML file to map onto.
        drop_reference_pose: drop a first frame that is a reference pose rather than part of the
            take (the cgspeed CMU files start with a T-pose: a jump no other frame makes).
    """

    preset: str = "auto"
    mapping_file: str = ""
    scale: Literal["rig", "source"] = "rig"
    rig: str = "paper18"
    drop_reference_pose: bool = True

    def __post_init__(self) -> None:
        if self.preset not in ("auto", "topology") and self.preset not in preset_names():
            raise ConfigError(f"stages.map.preset: Invalid preset {self.preset!r}. Valid names: {['auto', 'topology', *preset_names()]}")


def detect_mapping(skeleton: Skeleton, config: MapConfig = MapConfig()) -> tuple[Mapping, dict[str, float]]:
    """The mapping ``config`` asks for, and every preset's coverage of the skeleton's names."""
    if config.mapping_file:
        preset = load_preset(Path(config.mapping_file))
        mapping = resolve(preset, skeleton)
        return Mapping(**{**mapping.__dict__, "preset": f"file:{Path(config.mapping_file).name}"}), {}
    if config.preset == "topology":
        return map_by_topology(skeleton), {}
    if config.preset != "auto":
        return resolve(load_preset(config.preset), skeleton), {}
    preset, _, table = best_preset(skeleton)
    if preset is not None:
        return resolve(preset, skeleton), table
    return map_by_topology(skeleton), table


class MapStage(Stage):
    """Map the clip onto the 18-bone rig."""

    name = "map"
    version = "1"
    consumes = ("source",)
    produces = ("rig", "mapping")
    Config = MapConfig

    def assets(self, config: MapConfig) -> MappingABC[str, Asset]:
        """The rig, and the mapping file or the packaged presets the mapping comes from."""
        found: dict[str, Asset] = dict(rig_assets(config.rig, "stages.map.rig"))
        if config.mapping_file:
            found["stages.map.mapping_file"] = Path(config.mapping_file)
        elif config.preset != "topology":
            names = preset_names() if config.preset == "auto" else [config.preset]
            found.update((f"stages.map.preset.{name}", packaged(f"mappings/{name}.toml")) for name in names)
        return found

    def run(self, inputs: MappingABC[str, Any], config: MapConfig, context: StageContext) -> MappingABC[str, Any]:
        source: Motion = inputs["source"]
        dropped = config.drop_reference_pose and _starts_with_reference_pose(source)
        if dropped:
            context.warn("map: frame 0 is a reference pose, not part of the take (it jumps to frame 1); dropped")
            source = source.frames(1)
        rig = load_rig(config.rig)
        mapping, scores = detect_mapping(source.skeleton, config)
        result = retarget(source, mapping, rig, scale_to_source=config.scale == "source")
        names = source.skeleton.names
        report: dict[str, Any] = {
            "preset": mapping.preset,
            "confidence": mapping.confidence,
            "mapped": {bone: joints for bone, joints in mapping.named(source.skeleton).items() if joints},
            "unmapped": [names[j] for j in mapping.unmapped],
            "clamped_frames": result.clamped_frames,
            "dropped_first_frame": dropped,
            "rig": config.rig,
            "scale_mode": config.scale,
            "scale": round(result.scale, 6),
            **mapping_measures(source, mapping, result.motion, rig),
        }
        if scores:
            report["preset_scores"] = scores
        for bone, count in result.clamped_frames.items():
            if count > 0.2 * source.num_frames:
                context.warn(f"map: {bone} was outside its joint limits on {count} of {source.num_frames} frames (clamped)")
        return {"rig": result.motion, "mapping": Report(report)}


def _starts_with_reference_pose(motion: Motion) -> bool:
    """Whether frame 0 jumps to frame 1 by far more than any later frame moves (and by 10 cm)."""
    if motion.num_frames < 10:
        return False
    points = world_positions(motion)
    points = points - points[:, :1]  # the pose, not where it is
    steps = np.linalg.norm(np.diff(points, axis=0), axis=-1).max(axis=1)
    return bool(steps[0] > 0.10 and steps[0] > 8.0 * np.percentile(steps[1:], 99))


def mapping_from_report(report: MappingABC[str, Any], skeleton: Skeleton) -> Mapping:
    """The :class:`Mapping` a map stage's report describes, on the source skeleton."""
    try:
        chains = {bone: tuple(skeleton.index(n) for n in report["mapped"].get(bone, [])) for bone in RIG_BONES}
    except (KeyError, MocapError) as exc:
        raise StageError(f"export: the mapping report does not fit the source skeleton ({exc})") from None
    return finish(str(report["preset"]), float(report["confidence"]), chains, skeleton)
