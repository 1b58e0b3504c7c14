"""Static HTML pages for people: ``OUT/<clip>/report.html`` per clip and ``OUT/index.html`` per batch.

Both pages are self-contained: the styles, the plots (inline SVG) and the index's sorting script
are in the page, and images are the clip folder's own files by relative link, so a folder can be
copied, zipped or opened from a file share with no server and no network.

The clip page is built from the clip's report.json values and, when the ``preview`` stage ran,
``preview/timeline.json`` (the plotted series). It leaves out what changes from run to run on the
same inputs (seconds, cache hits), so a rerun leaves it untouched; report.json has those.
"""

from __future__ import annotations

import html
import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = ["clip_page", "index_page", "clip_metrics", "timeline_from_json"]

_LEVEL_FILL = {1: "#5fb760", 2: "#f0b43c", 3: "#e0584f"}
_SERIES_COLOURS = ("#3b7dd8", "#e0584f", "#5fb760", "#a365d6", "#f0a030", "#2bb5b5", "#888888")

_STYLE = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;background:#f4f4f2;color:#222}
header{background:#25282c;color:#eee;padding:14px 24px}
header h1{margin:0;font-size:20px;font-weight:600}
header .sub{color:#aab;font-size:13px}
main{padding:16px 24px;max-width:1400px}
section{background:#fff;border-radius:6px;padding:12px 16px;margin:0 0 16px;box-shadow:0 1px 2px rgba(0,0,0,.08)}
h2{font-size:16px;margin:0 0 8px}
table{border-collapse:collapse}
td,th{padding:3px 10px 3px 0;text-align:left;vertical-align:top}
th{font-weight:600;color:#555}
td.num,th.num{text-align:right}
.badge{display:inline-block;padding:1px 8px;border-radius:10px;font-size:12px;font-weight:600;color:#fff}
.ok{background:#4c9a4e}.failed{background:#c9443b}.fall{background:#d07a28}.none{background:#888}
.reason{background:#fdecea;border-left:4px solid #c9443b;padding:8px 12px;font-family:ui-monospace,monospace}
.media img{max-width:100%;border-radius:4px;margin:0 12px 8px 0;vertical-align:top}
.plots svg{display:block;margin:0 0 10px}
.legend span{margin-right:14px;font-size:12px}
.legend i{display:inline-block;width:12px;height:3px;margin-right:4px;vertical-align:middle}
ul.warn li{color:#8a5a00}
code{font-family:ui-monospace,monospace;font-size:12px}
#clips th{cursor:pointer;user-select:none;white-space:nowrap}
#clips th.sorted::after{content:" \\25BE"}
#clips td{border-top:1px solid #eee;padding:4px 12px 4px 0}
#clips img{height:54px;border-radius:3px;display:block}
#clips .why{font-size:12px;color:#8b2a22;max-width:460px;word-break:break-word}
section.wide{overflow-x:auto}
"""

_SORT_SCRIPT = """
(function(){
  var table=document.getElementById('clips');
  if(!table){return;}
  var body=table.tBodies[0];
  Array.prototype.forEach.call(table.tHead.rows[0].cells,function(th,col){
    th.addEventListener('click',function(){
      var rows=Array.prototype.slice.call(body.rows);
      var dir=th.getAttribute('data-dir')==='asc'?-1:1;
      rows.sort(function(a,b){
        var x=a.cells[col].getAttribute('data-sort'),y=b.cells[col].getAttribute('data-sort');
        var nx=parseFloat(x),ny=parseFloat(y);
        if(!isNaN(nx)&&!isNaN(ny)){return dir*(nx-ny);}
        return dir*String(x).localeCompare(String(y));
      });
      rows.forEach(function(r){body.appendChild(r);});
      Array.prototype.forEach.call(table.tHead.rows[0].cells,function(c){c.classList.remove('sorted');c.removeAttribute('data-dir');});
      th.classList.add('sorted');th.setAttribute('data-dir',dir===1?'asc':'desc');
    });
  });
})();
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _page(title: str, subtitle: str, body: str, script: str = "") -> str:
    tail = f"<script>{script}</script>" if script else ""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_STYLE}</style></head>'
            f'<body><header><h1>{_e(title)}</h1><div class="sub">{subtitle}</div></header><main>{body}</main>{tail}</body></html>\n')


def _fmt(value: Any, scale: float = 1.0, digits: int = 2, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return f"{value * scale:.{digits}f}{unit}"
    return _e(value)


# ------------------------------------------------------------------------------------ plots


def _ticks(low: float, high: float, count: int = 5) -> list[float]:
    span = max(high - low, 1e-9)
    raw = span / count
    magnitude = 10 ** int(f"{raw:e}".split("e")[1])
    step = next(m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw)
    first = step * -(-low // step)
    return [round(first + k * step, 10) for k in range(int((high - first) / step + 1e-9) + 1)]


def _plot(title: str, t: Sequence[float], series: Mapping[str, Sequence[float]], unit: str, *,
          spans: Iterable[tuple[float, float, str, str]] = (), marks: Iterable[tuple[float, str]] = (), height: int = 170) -> str:
    """An SVG line plot of ``series`` over ``t``; ``spans`` are shaded (start, end, colour, label)
    and ``marks`` vertical lines (time, label)."""
    width, left, right, top, bottom = 900, 92, 12, 22, 26
    values = [v for s in series.values() for v in s if v is not None]
    if not t or not values:
        return ""
    t0, t1 = float(t[0]), float(t[-1]) if len(t) > 1 and t[-1] > t[0] else float(t[0]) + 1.0
    lo, hi = min(0.0, min(values)), max(values)
    hi = hi if hi > lo else lo + 1.0
    hi += 0.05 * (hi - lo)

    def x(v: float) -> float:
        return left + (v - t0) / (t1 - t0) * (width - left - right)

    def y(v: float) -> float:
        return top + (hi - v) / (hi - lo) * (height - top - bottom)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" aria-label="{_e(title)}">',
             f'<text x="{left}" y="14" font-size="13" font-weight="600" fill="#333">{_e(title)}</text>']
    for start, end, colour, label in spans:
        parts.append(f'<rect x="{x(start):.1f}" y="{top}" width="{max(1.0, x(end) - x(start)):.1f}" height="{height - top - bottom}" fill="{colour}" opacity="0.18"><title>{_e(label)}</title></rect>')
    for tick in _ticks(lo, hi, 4):
        parts.append(f'<line x1="{left}" x2="{width - right}" y1="{y(tick):.1f}" y2="{y(tick):.1f}" stroke="#e6e6e6"/>'
                     f'<text x="{left - 6}" y="{y(tick) + 4:.1f}" font-size="11" text-anchor="end" fill="#666">{tick:g}</text>')
    for tick in _ticks(t0, t1, 10):
        parts.append(f'<text x="{x(tick):.1f}" y="{height - 8}" font-size="11" text-anchor="middle" fill="#666">{tick:g} s</text>')
    parts.append(f'<text x="{left - 40}" y="{(top + height - bottom) / 2:.0f}" font-size="11" fill="#666" transform="rotate(-90 {left - 40} {(top + height - bottom) / 2:.0f})" text-anchor="middle">{_e(unit)}</text>')
    for time, label in marks:
        parts.append(f'<line x1="{x(time):.1f}" x2="{x(time):.1f}" y1="{top}" y2="{height - bottom}" stroke="#c9443b" stroke-dasharray="3 3"><title>{_e(label)}</title></line>')
    for k, (name, data) in enumerate(series.items()):
        points = " ".join(f"{x(float(a)):.1f},{y(float(b)):.1f}" for a, b in zip(t, data) if b is not None)
        parts.append(f'<polyline fill="none" stroke="{_SERIES_COLOURS[k % len(_SERIES_COLOURS)]}" stroke-width="1.6" points="{points}"><title>{_e(name)}</title></polyline>')
    parts.append("</svg>")
    legend = "".join(f'<span><i style="background:{_SERIES_COLOURS[k % len(_SERIES_COLOURS)]}"></i>{_e(name)}</span>' for k, name in enumerate(series))
    return "".join(parts) + f'<div class="legend">{legend}</div>'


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
        parts.append(f'<text x="{left - 6}" y="{y + 10}" font-size="11" text-anchor="end" fill="#666">{_e(bone)}</text>')
        for c in [*feet, *contacts]:
            if c["bone"] == bone:
                parts.append(f'<rect x="{x(c["start"]):.1f}" y="{y}" width="{max(1.0, x(c["end"]) - x(c["start"])):.1f}" height="11" fill="{"#7a8a99" if c in feet else "#c9443b"}"/>')
    for p in pushes:
        a, b = float(p.get("time", 0.0)), float(p.get("time", 0.0)) + float(p.get("duration", 0.0))
        parts.append(f'<rect x="{x(a):.1f}" y="20" width="{max(2.0, x(b) - x(a)):.1f}" height="{height - 24}" fill="#a365d6" opacity="0.35">'
                     f'<title>{_e(p.get("body"))}: {_e(p.get("force"))} N for {_e(p.get("duration"))} s</title></rect>')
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
        out.append(_plot("Tracking error per segment (joints relative to the hip, against the reference)", t, errors, "cm", spans=spans, marks=marks))
    hip = timeline.get("hip_height_m") or {}
    if hip:
        out.append(_plot("Hip height", t, hip, "m", spans=spans, marks=marks))
    if timeline.get("root_assist_n"):
        weight = timeline.get("body_weight_n")
        if weight:  # in body weights, against the body-weight line: how much of the body the assist carries
            series = {"assist": [v / weight for v in timeline["root_assist_n"]]}
            for part in ("vertical", "horizontal"):
                if timeline.get(f"root_assist_{part}_n"):
                    series[part] = [v / weight for v in timeline[f"root_assist_{part}_n"]]
            series["body weight"] = [1.0] * len(t)
            out.append(_plot("Root assist force, in body weights", t, series, "x weight", spans=spans, marks=marks))
        else:
            out.append(_plot("Root assist force", t, {"force": timeline["root_assist_n"]}, "N", spans=spans, marks=marks))
    return "".join(out)


# ------------------------------------------------------------------------------------ pages


def clip_metrics(report: Mapping[str, Any]) -> dict[str, Any]:
    """The few numbers a batch table shows for one clip, from its report.json values."""
    tracking = report.get("tracking") or {}
    mapping = report.get("mapping") or {}
    mpjpe = tracking.get("mpjpe_m") or {}
    fall = tracking.get("fall")
    motion = report.get("motion") or {}
    return {
        "frames": motion.get("frames"),
        "fps": motion.get("fps"),
        "fall": fall.get("direction") if isinstance(fall, Mapping) else None,
        "mpjpe_m": mpjpe.get("all"),
        "mpjpe_upper_m": mpjpe.get("upper_body"),
        "mpjpe_lower_m": mpjpe.get("lower_body"),
        "foot_skate_cm_s": tracking.get("foot_skate_cm_s"),
        "realtime_factor": tracking.get("realtime_factor"),
        "mapping_confidence": mapping.get("confidence"),
        "warnings": len(report.get("warnings") or []),
    }


def _table(rows: Iterable[tuple[str, str]]) -> str:
    return "<table>" + "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows) + "</table>"


def clip_page(report: Mapping[str, Any], timeline: Mapping[str, Any] | None = None) -> str:
    """report.html for one clip: ``report`` is its report.json values."""
    clip = str(report.get("clip", "clip"))
    motion = report.get("motion") or {}
    tracking = report.get("tracking") or {}
    mapping = report.get("mapping") or {}
    outputs = [str(o) for o in report.get("outputs") or []]
    status = str(report.get("status", "ok"))
    fall = tracking.get("fall")
    badges = f'<span class="badge {"ok" if status == "ok" else "failed"}">{_e(status)}</span> '
    if tracking:
        badges += f'<span class="badge fall">fall: {_e(fall["direction"])} at {fall["t"]:.2f} s</span>' if fall else '<span class="badge none">no fall</span>'
    subtitle = f'{badges} &nbsp; {_e(report.get("input", ""))}'
    body = []
    if status != "ok":
        body.append(f'<section><h2>Failed at {_e(report.get("stage"))}</h2><div class="reason">{_e(report.get("reason"))}</div></section>')
    media = [f'<img src="{_e(o)}" alt="{_e(o)}">' for o in outputs if o.endswith("_preview.gif")]
    media += [f'<a href="{_e(o)}"><img src="{_e(o)}" alt="{_e(o)}"></a>' for o in outputs if "contact_sheet" in o]
    if media:
        body.append(f'<section class="media"><h2>Preview</h2>{"".join(media)}</section>')
    if timeline:
        body.append(f'<section class="plots"><h2>Over time</h2>{_plots(timeline)}</section>')
    facts = [("frames", _fmt(motion.get("frames"), digits=0)), ("frame rate", _fmt(motion.get("fps"), digits=3, unit=" fps")),
             ("duration", _fmt(motion.get("duration_s"), digits=2, unit=" s")), ("source", f'{_e(motion.get("format", "-"))}, {_e(motion.get("units", "-"))}, {_e(motion.get("up_axis", "-"))} up')]
    if tracking:
        mpjpe = tracking.get("mpjpe_m") or {}
        assist = tracking.get("root_assist") or {}
        facts += [
            ("MPJPE all / lower / upper", " / ".join(_fmt(mpjpe.get(k), 100.0, 2) for k in ("all", "lower_body", "upper_body")) + " cm"),
            ("stance foot skate", _fmt(tracking.get("foot_skate_cm_s"), digits=2, unit=" cm/s")),
            ("max penetration", _fmt(tracking.get("max_penetration_m"), 1000.0, 1, " mm")),
            ("lowest hip / reference", _fmt(tracking.get("hip_height_ratio_min"), digits=2)),
            ("head impact speed", _fmt(tracking.get("head_impact_speed"), digits=2, unit=" m/s")),
            ("root assist", f'{_fmt(assist.get("impulse_Ns"), digits=1)} N s, {_fmt(assist.get("mean_fraction_of_weight"), 100.0, 1)} % of body weight on the mean, '
                            f'{_fmt(assist.get("peak_fraction_of_weight"), 100.0, 0)} % at its peak, acting on {_fmt(assist.get("acting_fraction_of_ticks"), 100.0, 0)} % of the ticks'),
            ("first ground contacts", ", ".join(f"{_e(b)} {s:.2f} s" for b, s in (tracking.get("first_ground_contact") or {}).items()) or "-"),
            ("engine", f'MuJoCo {_e(tracking.get("mujoco_version", ""))}, {_fmt(tracking.get("timestep"), 1000.0, 1)} ms step, {_fmt(tracking.get("control_rate"), digits=0)} Hz control'),
        ]
    body.append(f'<section><h2>Metrics</h2>{_table(facts)}</section>')
    mapped = mapping.get("mapped") or {}
    if mapped:
        per_bone = (mapping.get("direction_error_deg") or {}).get("per_bone") or {}
        clamped = mapping.get("clamped_frames") or {}
        rows = "".join(
            f'<tr><td>{_e(bone)}</td><td>{_e(", ".join(joints))}</td><td class="num">{_fmt((per_bone.get(bone) or {}).get("mean"), digits=2)}</td>'
            f'<td class="num">{_fmt((per_bone.get(bone) or {}).get("max"), digits=2)}</td><td class="num">{_e(clamped.get(bone, 0))}</td></tr>'
            for bone, joints in mapped.items())
        body.append(f'<section><h2>Mapping</h2><p>preset {_e(mapping.get("preset", "-"))}, confidence {_fmt(mapping.get("confidence"), digits=2)}</p>'
                    f'<table><thead><tr><th>rig bone</th><th>source joints</th><th class="num">mean error (deg)</th><th class="num">max</th>'
                    f'<th class="num">clamped frames</th></tr></thead><tbody>{rows}</tbody></table></section>')
    warnings = report.get("warnings") or []
    if warnings:
        body.append('<section><h2>Warnings</h2><ul class="warn">' + "".join(f"<li>{_e(w)}</li>" for w in warnings) + "</ul></section>")
    stages = report.get("stages") or []
    if stages:
        body.append("<section><h2>Stages</h2><table>" + "".join(f'<tr><td>{_e(s["name"])}</td><td>version {_e(s["version"])}</td><td><code>{_e(str(s["key"])[:16])}</code></td></tr>' for s in stages) + "</table></section>")
    files = [o for o in outputs if not o.startswith("preview/")]
    frames = len(outputs) - len(files)
    listing = "".join(f'<li><a href="{_e(o)}">{_e(o)}</a></li>' for o in files)
    if frames:
        listing += f"<li>preview/: {frames} files (the frame sequence and timeline.json)</li>"
    body.append(f'<section><h2>Files</h2><ul>{listing}<li><a href="report.json">report.json</a></li></ul></section>')
    return _page(clip, subtitle, "".join(body))


def _cell(value: Any, text: str | None = None, css: str = "num") -> str:
    """A table cell sorted by ``value``, showing ``text`` (default: the value, or - for none)."""
    key = "" if value is None else value
    return f'<td class="{css}" data-sort="{_e(key)}">{text if text is not None else _e("-" if value is None else value)}</td>'


def _cm(value: Any) -> str:
    return _cell(None if value is None else round(value * 100.0, 2))


def index_page(summary: Mapping[str, Any], title: str = "mocap batch") -> str:
    """index.html for a batch, from its summary.json values: failures first, sortable columns."""
    results = sorted(summary.get("results") or [], key=lambda r: (r.get("status") == "ok", str(r.get("clip"))))
    head = ("", "clip", "status", "fall", "MPJPE (cm)", "upper (cm)", "skate (cm/s)", "real-time", "frames", "warnings", "input")
    rows = []
    for r in results:
        m = r.get("metrics") or {}
        clip = str(r.get("clip"))
        thumbs = [o for o in r.get("outputs") or [] if o.endswith("_thumbnail.jpg")]
        thumb = f'<a href="{_e(clip)}/report.html"><img src="{_e(thumbs[0])}" alt="{_e(clip)}"></a>' if thumbs else ""
        ok = r.get("status") == "ok"
        status = '<span class="badge ok">ok</span>' if ok else f'<span class="badge failed">failed</span> at {_e(r.get("stage"))}<div class="why">{_e(r.get("reason"))}</div>'

        rows.append("<tr>" + _cell(0 if ok else 1, thumb, "") + _cell(clip, f'<a href="{_e(clip)}/report.html">{_e(clip)}</a>', "")
                    + _cell(0 if ok else 1, status, "") + _cell(m.get("fall") or "", _e(m.get("fall") or "-"), "") + _cm(m.get("mpjpe_m")) + _cm(m.get("mpjpe_upper_m"))
                    + _cell(m.get("foot_skate_cm_s")) + _cell(m.get("realtime_factor")) + _cell(m.get("frames")) + _cell(m.get("warnings"))
                    + _cell(r.get("input"), f'<code title="{_e(r.get("input"))}">{_e(str(r.get("input")).replace(chr(92), "/").rsplit("/", 1)[-1])}</code>', "") + "</tr>")
    header = "".join(f'<th class="{"num" if h in ("MPJPE (cm)", "upper (cm)", "skate (cm/s)", "real-time", "frames", "warnings") else ""}">{_e(h)}</th>' for h in head)
    subtitle = (f'{_e(summary.get("clips", len(results)))} clips: {_e(summary.get("succeeded", 0))} done, {_e(summary.get("failed", 0))} failed'
                f' &nbsp; mocap {_e(summary.get("mocap_version", ""))}')
    table = f'<section class="wide"><table id="clips"><thead><tr>{header}</tr></thead><tbody>{"".join(rows)}</tbody></table></section>'
    return _page(title, subtitle, table, _SORT_SCRIPT)


def timeline_from_json(data: bytes) -> dict[str, Any] | None:
    """preview/timeline.json's values, or ``None`` when they cannot be read."""
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None
