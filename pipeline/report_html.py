"""Static HTML pages for people: ``OUT/<clip>/report.html`` per clip and ``OUT/index.html`` per batch.

Both pages are self-contained: the styles, the plots (inline SVG) and the index's sorting script
are in the page, and images are the clip folder's own files by relative link, so a folder can be
copied, zipped or opened from a file share with no server and no network.

The clip page is built from the clip's report.json values and the parts the stages give
(:mod:`~mocap.pipeline.reporting`), the index from summary.json's values and the stages' columns;
stages build their fragments with :func:`escape`, :func:`fmt`, :func:`plot` and :func:`table`. The
clip page leaves out what changes from run to run on the same inputs (seconds, cache hits), so a
rerun leaves it untouched; report.json has those.
"""

from __future__ import annotations

import html
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .reporting import Column, ReportPart

__all__ = ["clip_page", "escape", "fmt", "index_page", "plot", "table"]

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
.ok{background:#4c9a4e}.failed{background:#c9443b}.warn{background:#d07a28}.none{background:#888}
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


# ------------------------------------------------------------------------------------ pages


def table(rows: Iterable[tuple[str, str]]) -> str:
    """A two-column table of ``(label, HTML)`` rows (labels are escaped)."""
    return "<table>" + "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows) + "</table>"


def clip_page(report: Mapping[str, Any], parts: Sequence[ReportPart] = ()) -> str:
    """report.html for one clip: ``report`` is its report.json values, ``parts`` the stages'."""
    clip = str(report.get("clip", "clip"))
    motion = report.get("motion") or {}
    outputs = [str(o) for o in report.get("outputs") or []]
    status = str(report.get("status", "ok"))
    badges = f'<span class="badge {"ok" if status == "ok" else "failed"}">{_e(status)}</span> ' + "".join(p.badges for p in parts)
    subtitle = f'{badges} &nbsp; {_e(report.get("input", ""))}'
    body = []
    if status != "ok":
        body.append(f'<section><h2>Failed at {_e(report.get("stage"))}</h2><div class="reason">{_e(report.get("reason"))}</div></section>')
    body.extend(p.media for p in parts if p.media)
    facts = [("frames", _fmt(motion.get("frames"), digits=0)), ("frame rate", _fmt(motion.get("fps"), digits=3, unit=" fps")),
             ("duration", _fmt(motion.get("duration_s"), digits=2, unit=" s")), ("source", f'{_e(motion.get("format", "-"))}, {_e(motion.get("units", "-"))}, {_e(motion.get("up_axis", "-"))} up')]
    facts += [row for p in parts for row in p.facts]
    body.append(f'<section><h2>Metrics</h2>{table(facts)}</section>')
    body.extend(p.sections for p in parts if p.sections)
    warnings = report.get("warnings") or []
    if warnings:
        body.append('<section><h2>Warnings</h2><ul class="warn">' + "".join(f"<li>{_e(w)}</li>" for w in warnings) + "</ul></section>")
    stages = report.get("stages") or []
    if stages:
        body.append("<section><h2>Stages</h2><table>" + "".join(f'<tr><td>{_e(s["name"])}</td><td>version {_e(s["version"])}</td><td><code>{_e(str(s["key"])[:16])}</code></td></tr>' for s in stages) + "</table></section>")
    folders = {name: text for p in parts for name, text in p.folders.items()}
    files = [o for o in outputs if "/" not in o]
    listing = "".join(f'<li><a href="{_e(o)}">{_e(o)}</a></li>' for o in files)
    for folder in sorted({o.split("/", 1)[0] for o in outputs if "/" in o}):
        count = sum(1 for o in outputs if o.startswith(folder + "/"))
        listing += f"<li>{_e(folder)}/: {count} files" + (f" ({_e(folders[folder])})" if folder in folders else "") + "</li>"
    body.append(f'<section><h2>Files</h2><ul>{listing}<li><a href="report.json">report.json</a></li></ul></section>')
    return _page(clip, subtitle, "".join(body))


def _cell(value: Any, text: str | None = None, css: str = "num") -> str:
    """A table cell sorted by ``value``, showing ``text`` (default: the value, or - for none)."""
    key = "" if value is None else value
    return f'<td class="{css}" data-sort="{_e(key)}">{text if text is not None else _e("-" if value is None else value)}</td>'


def index_page(summary: Mapping[str, Any], columns: Sequence[Column] = (), title: str = "mocap batch") -> str:
    """index.html for a batch, from its summary.json values: failures first, sortable columns;
    ``columns``: the stages' (:func:`~mocap.pipeline.reporting.columns_of`), those any clip has a
    value for."""
    results = sorted(summary.get("results") or [], key=lambda r: (r.get("status") == "ok", str(r.get("clip"))))
    shown = [c for c in columns if any((r.get("metrics") or {}).get(c.key) is not None for r in results)]
    head = [("", False), ("clip", False), ("status", False), *((c.label, c.numeric) for c in shown), ("frames", True), ("warnings", True), ("input", False)]
    rows = []
    for r in results:
        m = r.get("metrics") or {}
        clip = str(r.get("clip"))
        thumbs = [o for o in r.get("outputs") or [] if o.endswith("_thumbnail.jpg")]
        thumb = f'<a href="{_e(clip)}/report.html"><img src="{_e(thumbs[0])}" alt="{_e(clip)}"></a>' if thumbs else ""
        ok = r.get("status") == "ok"
        status = '<span class="badge ok">ok</span>' if ok else f'<span class="badge failed">failed</span> at {_e(r.get("stage"))}<div class="why">{_e(r.get("reason"))}</div>'
        cells = "".join(_column_cell(c, m.get(c.key)) for c in shown)
        rows.append("<tr>" + _cell(0 if ok else 1, thumb, "") + _cell(clip, f'<a href="{_e(clip)}/report.html">{_e(clip)}</a>', "")
                    + _cell(0 if ok else 1, status, "") + cells + _cell(m.get("frames")) + _cell(m.get("warnings"))
                    + _cell(r.get("input"), f'<code title="{_e(r.get("input"))}">{_e(str(r.get("input")).replace(chr(92), "/").rsplit("/", 1)[-1])}</code>', "") + "</tr>")
    header = "".join(f'<th class="{"num" if numeric else ""}">{_e(label)}</th>' for label, numeric in head)
    subtitle = (f'{_e(summary.get("clips", len(results)))} clips: {_e(summary.get("succeeded", 0))} done, {_e(summary.get("failed", 0))} failed'
                f' &nbsp; mocap {_e(summary.get("mocap_version", ""))}')
    table = f'<section class="wide"><table id="clips"><thead><tr>{header}</tr></thead><tbody>{"".join(rows)}</tbody></table></section>'
    return _page(title, subtitle, table, _SORT_SCRIPT)


def _column_cell(column: Column, value: Any) -> str:
    if not column.numeric:
        return _cell(value or "", _e(value or "-"), "")
    if column.digits is not None and value is not None:
        value = round(value * column.scale, column.digits)
    return _cell(value)




#: The helpers stages build their parts with.
escape = _e
fmt = _fmt
plot = _plot
