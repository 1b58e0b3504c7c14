"""The ``map`` stage: any humanoid skeleton onto the 18-bone rig.

Modules: :mod:`.names` (name normalisation), :mod:`.mapping` (presets in ``configs/mappings``,
their scores, the :class:`~.mapping.Mapping` they give), :mod:`.topology` (mapping by shape, and
the refusal of non-humanoids), :mod:`.reference` (the clip's world pose and standing reference),
:mod:`.retarget` (the motion onto the rig from world bone directions, in the phases of
:mod:`.aims`, :mod:`.legs`, :mod:`.projection` and :mod:`.feet`), :mod:`.measures` (how faithful
the result is), :mod:`.back` (a rig motion back onto the source), :mod:`.character` (the user's
own character, read and mapped), :mod:`.onto` and :mod:`.stance` (a rig motion on it, its feet
kept planted). Consumes ``source``, produces ``rig``, the ``mapping`` report and the typed ``clip_mapping``
(:class:`mocap.stages.handoffs.ClipMapping`) the export stage reads. ``README.md`` beside this file lists the gotchas.
"""

from __future__ import annotations

from collections.abc import Mapping as MappingABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.pipeline.artifacts import Report
from mocap.pipeline.assets import Asset, packaged
from mocap.pipeline.errors import ConfigError
from mocap.pipeline.kinds import MAPPING, RIG, SOURCE
from mocap.pipeline.motion import Motion
from mocap.pipeline.reporting import ClipFiles, Description, Headline, ReportPart
from mocap.pipeline.rig import load_rig, rig_assets
from mocap.pipeline.skeleton import Skeleton
from mocap.pipeline.stage import Stage, StageContext
from mocap.stages.handoffs import CLIP_MAPPING, ClipMapping

from . import reporting
from .back import to_source
from .character import Character, load_character
from .inputs import feet_planted, source_segments
from .mapping import (
    Mapping,
    best_preset,
    load_preset,
    mapping_toml,
    nearest_preset_hint,
    preset_names,
    resolve,
)
from .measures import mapping_measures
from .onto import onto_character
from .reference import (
    Reference,
    clip_reference,
    leading_reference_frames,
    source_pose,
    standing_frame,
)
from .retarget import retarget
from .topology import NotHumanoid, map_by_topology

__all__ = [
    "Character", "MapConfig", "MapStage", "Mapping", "Reference", "detect_mapping", "load_character", "mapping_toml",
    "onto_character", "preset_names", "to_source",
]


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
        drop_reference_pose: drop the frames at the start that hold a reference pose rather than
            being part of the take (the cgspeed CMU files start with a T-pose: a jump no other
            frame makes), reported as ``dropped_leading_frames``.
    """

    preset: str = "auto"
    mapping_file: str = ""
    scale: Literal["rig", "source"] = "rig"
    rig: str = "paper18"
    drop_reference_pose: bool = True

    def __post_init__(self) -> None:
        if self.preset not in ("auto", "topology") and self.preset not in preset_names():
            raise ConfigError(f"stages.map.preset: Invalid preset {self.preset!r}. Valid names: {['auto', 'topology', *preset_names()]}")


def detect_mapping(skeleton: Skeleton, config: MapConfig = MapConfig(), *, points: np.ndarray | None = None) -> tuple[Mapping, dict[str, float]]:
    """The mapping ``config`` asks for, and every preset's coverage of the skeleton's names.
    ``points`` ``(F, P, 3)``: the clip's world pose, from which the shape is read when no preset
    names the joints (default: the zero pose)."""
    def by_shape() -> Mapping:
        standing = None if points is None else points[standing_frame(points, tips=_tips(skeleton))]
        return map_by_topology(skeleton, standing, points)

    if config.mapping_file:
        preset = load_preset(Path(config.mapping_file))
        mapping = resolve(preset, skeleton)
        return Mapping(**{**mapping.__dict__, "preset": f"file:{Path(config.mapping_file).name}"}), {}
    if config.preset == "topology":
        return by_shape(), {}
    if config.preset != "auto":
        return resolve(load_preset(config.preset), skeleton), {}
    best, _, table = best_preset(skeleton)
    if best is not None:
        return resolve(best, skeleton), table
    try:
        return by_shape(), table
    except NotHumanoid as exc:
        raise exc.with_hint(nearest_preset_hint(skeleton)) from None


class MapStage(Stage[MapConfig]):
    """Map the clip onto the 18-bone rig."""

    name = "map"
    version = "4"  # 2: a standing frame of the clip, not the zero pose, as the reference; 3: the untwist keeps a limb's twist from frame to frame;
    # 4: the typed clip_mapping for the export stage, and only the reference's frame in the report
    consumes = (SOURCE.name,)
    produces = (RIG.name, MAPPING.name, CLIP_MAPPING.name)
    Config = MapConfig

    def describe(self, motion: Motion, *, save_to: Path | None = None) -> Description:
        """The mapping this stage would detect for ``motion`` (``save_to``: written as a preset)."""
        return reporting.describe(motion, save_to)

    def headline(self, reports: MappingABC[str, Any]) -> Headline:
        return reporting.headline(reports)

    def report_part(self, reports: MappingABC[str, Any], clip: ClipFiles) -> ReportPart:
        return reporting.report_part(reports)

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
        source = SOURCE.of(inputs)
        whole = source_pose(source)
        dropped = leading_reference_frames(whole.points) if config.drop_reference_pose else 0
        pose = whole.frames(dropped)
        if dropped:
            frames = "frame 0 is" if dropped == 1 else f"frames 0 to {dropped - 1} are"
            context.warn(f"map: {frames} a reference pose, not part of the take (it jumps to frame {dropped}); dropped")
            source = source.frames(dropped)
        rig = load_rig(config.rig)
        mapping, scores = detect_mapping(source.skeleton, config, points=pose.points)
        table = source_segments(mapping, whole.points, rig)  # every step below reads these
        dt = float(source.frame_time_s)
        take = table.frames(dropped)
        planted = feet_planted(take.named(), dt)  # the one contact definition, for the reference and the legs alike
        reference = clip_reference(whole, mapping, source.skeleton, leading=dropped, frame_time_s=dt, segments=table.named(), planted=planted)
        result = retarget(source, mapping, rig, scale_to_source=config.scale == "source", pose=pose, reference=reference, planted=planted,
                          segments=take)
        names = source.skeleton.names
        report: dict[str, Any] = {
            "preset": mapping.preset,
            "confidence": mapping.confidence,
            "mapped": {bone: joints for bone, joints in mapping.named(source.skeleton).items() if joints},
            "unmapped": [names[j] for j in mapping.unmapped],
            "clamped_frames": result.clamped_frames,
            "dropped_leading_frames": dropped,
            "reference": {"frame": reference.frame, "held": reference.held},
            "rig": config.rig,
            "scale_mode": config.scale,
            "scale": round(result.scale, 6),
            **mapping_measures(source, mapping, result.motion, rig, source_points=pose.points, planted=result.planted),
        }
        if scores:
            report["preset_scores"] = scores
        for bone, count in result.clamped_frames.items():
            if count > 0.2 * source.num_frames:
                context.warn(f"map: {bone} was outside its joint limits on {count} of {source.num_frames} frames (clamped)")
        handoff = ClipMapping(mapping=mapping, joint_names=source.skeleton.names, reference=reference, dropped_leading_frames=dropped, rig=config.rig,
                              scale_to_source=config.scale == "source")
        return {RIG.name: result.motion, MAPPING.name: Report(report), CLIP_MAPPING.name: handoff}


def _tips(skeleton: Skeleton) -> np.ndarray:
    """Indices of the skeleton's tips among its points: childless joints, then its end sites."""
    leaves = [j for j in range(skeleton.num_joints) if not skeleton.children(j) and j not in skeleton.end_site_parents]
    return np.array(leaves + [skeleton.num_joints + i for i in range(len(skeleton.end_site_parents))], dtype=np.intp)
