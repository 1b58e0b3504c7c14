"""The map stage's part of the reports: the mapping's confidence as a headline figure, and the
mapping table (each rig bone's source joints, their direction error, the frames clamped) on
report.html, from its ``mapping`` report."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mocap.pipeline.errors import MocapError
from mocap.pipeline.kinematics import world_positions
from mocap.pipeline.motion import Motion
from mocap.pipeline.report_html import escape, fmt
from mocap.pipeline.reporting import Description, Headline, ReportPart

__all__ = ["describe", "headline", "report_part"]


def describe(motion: Motion, save_to: Path | None) -> Description:
    """The mapping detected for ``motion`` (``mocap inspect``), written as a preset to ``save_to``."""
    from . import detect_mapping, mapping_toml

    try:
        mapping, _ = detect_mapping(motion.skeleton, points=world_positions(motion))
    except MocapError as exc:
        if save_to:
            raise
        return Description(key="mapping", value={"refused": str(exc)}, lines=(f"does not map onto the rig: {exc}",))
    lines = [f"maps onto the rig with {mapping.preset} (confidence {mapping.confidence:.2f})"]
    names = motion.skeleton.names
    unmapped = [names[j] for j in mapping.unmapped]
    if unmapped:
        lines[0] += f"; unmapped: {', '.join(unmapped)}"
    if save_to:
        save_to.write_text(mapping_toml(mapping, motion.skeleton), encoding="utf-8")
        lines.append(f"mapping saved to {save_to}")
    return Description(key="mapping", value={"preset": mapping.preset, "confidence": mapping.confidence, "unmapped": unmapped}, lines=tuple(lines))


def headline(reports: Mapping[str, Any]) -> Headline:
    confidence = (reports.get("mapping") or {}).get("confidence")
    return Headline(values={"mapping_confidence": confidence}, text="" if confidence is None else f"mapped {confidence:.2f}")


def report_part(reports: Mapping[str, Any]) -> ReportPart:
    mapping = reports.get("mapping") or {}
    mapped = mapping.get("mapped") or {}
    if not mapped:
        return ReportPart()
    per_bone = (mapping.get("direction_error_deg") or {}).get("per_bone") or {}
    clamped = mapping.get("clamped_frames") or {}
    rows = "".join(
        f'<tr><td>{escape(bone)}</td><td>{escape(", ".join(joints))}</td><td class="num">{fmt((per_bone.get(bone) or {}).get("mean"), digits=2)}</td>'
        f'<td class="num">{fmt((per_bone.get(bone) or {}).get("max"), digits=2)}</td><td class="num">{escape(clamped.get(bone, 0))}</td></tr>'
        for bone, joints in mapped.items())
    section = (f'<section><h2>Mapping</h2><p>preset {escape(mapping.get("preset", "-"))}, confidence {fmt(mapping.get("confidence"), digits=2)}</p>'
               f'<table><thead><tr><th>rig bone</th><th>source joints</th><th class="num">mean error (deg)</th><th class="num">max</th>'
               f'<th class="num">clamped frames</th></tr></thead><tbody>{rows}</tbody></table></section>')
    return ReportPart(sections=section)
