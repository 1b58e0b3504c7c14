"""The preview stage's part of report.html: the GIF and the contact sheet at the top of the page,
and, from its ``preview/timeline.json``, plots over time: the tracking level as a coloured band
with the ground contacts and perturbations, the tracking error per segment, the hip height
against the reference's and the root assist's force."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

from mocap.pipeline.report_html import escape, plot
from mocap.pipeline.reporting import ClipFiles, ReportPart

__all__ = ["TIMELINE", "report_part", "timeline_from_json"]

#: Where the preview writes the series it plots, in the clip's folder.
TIMELINE = "preview/timeline.json"
_LEVEL_FILL = {1: "#5fb760", 2: "#f0b43c", 3: "#e0584f"}


def report_part(clip: ClipFiles) -> ReportPart:
    outputs = clip.outputs
    if not any(o.startswith("preview/") or o.endswith(("_preview.gif", "_contact_sheet.png")) for o in outputs):
        return ReportPart()
    media = [f'<img src="{escape(o)}" alt="{escape(o)}">' for o in outputs if o.endswith("_preview.gif")]
    media += [f'<a href="{escape(o)}"><img src="{escape(o)}" alt="{escape(o)}"></a>' for o in outputs if "contact_sheet" in o]
    sections = f'<section class="media"><h2>Preview</h2>{"".join(media)}</section>' if media else ""
    data = clip.read(TIMELINE) if TIMELINE in outputs else None
    timeline = timeline_from_json(data) if data else None
    if timeline:
        sections += f'<section class="plots"><h2>Over time</h2>{_plots(timeline)}</section>'
    return ReportPart(media=sections, folders={"preview": "the frame sequence and timeline.json"})


def timeline_from_json(data: bytes) -> dict[str, Any] | None:
    """preview/timeline.json's values, or ``None`` when they cannot be read."""
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def _band(t: Sequence[float], levels: Sequence[int] | None, contacts: Sequence[Mapping[str, Any]], feet: Sequence[Mapping[str, Any]],
          pushes: Sequence[Mapping[str, Any]]) -> str:
    """The tracking level as a coloured band, then a row per foot and per other bone that touched
    the ground, with the perturbations marked."""
    if not t:
        return ""
    width, left, right = 900, 92, 12
    t0, t1 = float(t[0]), max(float(t[-1]), float(t[0]) + 1e-6)

    def x(v: float) -> float:
        return left + (min(max(v, t0), t1) - t0) / (t1 - t0) * (width - left - right)

    bones = sorted({c["bone"] for c in feet}) + sorted({c["bone"] for c in contacts})
    height = 24 + 16 * (1 + len(bones)) + 8
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" aria-label="tracking level and contacts">',
             f'<text x="{left}" y="14" font-size="13" font-weight="600" fill="#333">Tracking level, ground contacts, perturbations</text>',
             f'<text x="{left - 6}" y="34" font-size="11" text-anchor="end" fill="#666">level</text>']
    if levels:
        start = 0
        for k in range(1, len(levels) + 1):
            if k == len(levels) or levels[k] != levels[start]:
                end = float(t[k]) if k < len(t) else t1
                parts.append(f'<rect x="{x(float(t[start])):.1f}" y="24" width="{max(1.0, x(end) - x(float(t[start]))):.1f}" height="13" fill="{_LEVEL_FILL.get(int(levels[start]), "#999")}"><title>level {int(levels[start])} from {float(t[start]):.2f} s</title></rect>')
                start = k
    for row, bone in enumerate(bones, start=1):
        y = 24 + 16 * row
        parts.append(f'<text x="{left - 6}" y="{y + 10}" font-size="11" text-anchor="end" fill="#666">{escape(bone)}</text>')
        for c in [*feet, *contacts]:
            if c["bone"] == bone:
                parts.append(f'<rect x="{x(c["start"]):.1f}" y="{y}" width="{max(1.0, x(c["end"]) - x(c["start"])):.1f}" height="11" fill="{"#7a8a99" if c in feet else "#c9443b"}"/>')
    for p in pushes:
        a, b = float(p.get("time", 0.0)), float(p.get("time", 0.0)) + float(p.get("duration", 0.0))
        parts.append(f'<rect x="{x(a):.1f}" y="20" width="{max(2.0, x(b) - x(a)):.1f}" height="{height - 24}" fill="#a365d6" opacity="0.35">'
                     f'<title>{escape(p.get("body"))}: {escape(p.get("force"))} N for {escape(p.get("duration"))} s</title></rect>')
    parts.append("</svg>")
    legend = ('<div class="legend"><span><i style="background:#5fb760"></i>level 1 tracking</span><span><i style="background:#f0b43c"></i>level 2 reacting</span>'
              '<span><i style="background:#e0584f"></i>level 3 falling</span><span><i style="background:#7a8a99"></i>foot on the ground</span>'
              '<span><i style="background:#c9443b"></i>other bone on the ground</span><span><i style="background:#a365d6"></i>perturbation</span></div>')
    return "".join(parts) + legend


def _plots(timeline: Mapping[str, Any]) -> str:
    t = timeline.get("t") or []
    pushes = timeline.get("perturbations") or []
    spans = [(float(p["time"]), float(p["time"]) + float(p["duration"]), "#a365d6", f'{p.get("body")} push') for p in pushes]
    fall = timeline.get("fall")
    marks = [(float(fall["t"]), f'fall ({fall.get("direction")})')] if fall else []
    marks += [(float(b["t"]), f'braces {str(b.get("reference", "")).removeprefix("fall_")}') for b in (fall or {}).get("rebraced") or []]
    marks += [(float(c["start"]), f'{c["bone"]} touches the ground') for c in timeline.get("contacts") or []]
    out = [_band(t, timeline.get("level"), timeline.get("contacts") or [], timeline.get("foot_contacts") or [], pushes)]
    errors = {name: [v * 100.0 for v in values] for name, values in (timeline.get("segment_error_m") or {}).items()}
    if errors:
        out.append(plot("Tracking error per segment (joints relative to the hip, against the reference)", t, errors, "cm", spans=spans, marks=marks))
    hip = timeline.get("hip_height_m") or {}
    if hip:
        out.append(plot("Hip height", t, hip, "m", spans=spans, marks=marks))
    if timeline.get("root_assist_n"):
        weight = timeline.get("body_weight_n")
        if weight:  # in body weights, against the body-weight line: how much of the body the assist carries
            series = {"assist": [v / weight for v in timeline["root_assist_n"]]}
            for part in ("vertical", "horizontal"):
                if timeline.get(f"root_assist_{part}_n"):
                    series[part] = [v / weight for v in timeline[f"root_assist_{part}_n"]]
            series["body weight"] = [1.0] * len(t)
            out.append(plot("Root assist force, in body weights", t, series, "x weight", spans=spans, marks=marks))
        else:
            out.append(plot("Root assist force", t, {"force": timeline["root_assist_n"]}, "N", spans=spans, marks=marks))
    return "".join(out)
