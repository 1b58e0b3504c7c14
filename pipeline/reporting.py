"""What a stage puts on the pages and lines a batch writes: the reporting half of the stage contract.

The engine knows no stage by name. Each stage says, through :class:`~mocap.pipeline.stage.Stage`:

- ``headline(reports)``: a clip's few figures (:class:`Headline`): they go in ``summary.json``'s
  ``metrics``, in ``index.html``'s columns (those the stage declares in ``columns``) and, as a few
  words, on the clip's line in a log;
- ``report_part(reports, clip)``: what it adds to the clip's ``report.html`` (:class:`ReportPart`):
  badges beside the status, media at the top (images, plots), rows of the metrics table,
  sections after it, and what each output folder it writes holds;
- ``describe(motion)``: what it makes of a file's first clip in ``mocap inspect``
  (:class:`Description`; the map stage: the mapping it would detect).

``reports`` are the clip's reports by artifact name (``report.json``'s values: the map stage's
``mapping``, the track stage's ``tracking``); a stage reads its own. HTML fragments are built with
the helpers of :mod:`~mocap.pipeline.report_html` (``escape``, ``fmt``, ``plot``, ``table``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .stage import Stage

__all__ = ["ClipFiles", "Column", "Description", "Headline", "ReportPart", "columns_of", "headline_of", "parts_of"]


@dataclass(frozen=True, kw_only=True)
class Column:
    """A column of ``index.html``: the headline value ``key``, headed ``label``; numbers are shown
    times ``scale``, rounded to ``digits`` (``None``: as they are); text columns show ``-`` for none."""

    key: str
    label: str
    numeric: bool = True
    scale: float = 1.0
    digits: int | None = None


@dataclass(frozen=True, kw_only=True)
class Headline:
    """A clip's headline figures from one stage: ``values`` (JSON values by key, for
    ``summary.json`` and the index) and ``text``, a few words for the clip's line in a log."""

    values: Mapping[str, Any] = field(default_factory=dict)
    text: str = ""


@dataclass(frozen=True, kw_only=True)
class ClipFiles:
    """The files a clip's run wrote: ``outputs`` (names relative to its folder) and ``read(name)``
    (their bytes, or ``None``)."""

    outputs: Sequence[str]
    read: Callable[[str], bytes | None]


@dataclass(frozen=True, kw_only=True)
class ReportPart:
    """One stage's part of a clip's ``report.html`` (HTML fragments, escaped by the stage).

    Attributes:
        badges: beside the clip's status at the top; ``<span class="badge TONE">`` with TONE one
            of the page's ``ok`` (green), ``failed`` (red), ``warn`` (amber) or ``none`` (grey).
        media: sections at the top of the page (images, plots).
        facts: ``(label, HTML)`` rows of the metrics table.
        sections: sections after the metrics table.
        folders: output folder -> what it holds, for the list of files.
    """

    badges: str = ""
    media: str = ""
    facts: tuple[tuple[str, str], ...] = ()
    sections: str = ""
    folders: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Description:
    """What a stage makes of a file, for ``mocap inspect``: ``value`` under ``key`` in its JSON,
    ``lines`` in its text."""

    key: str
    value: Any
    lines: tuple[str, ...] = ()


def headline_of(stages: Sequence[Stage[Any]], reports: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The headline values of every stage, in pipeline order, and their texts."""
    values: dict[str, Any] = {}
    texts = []
    for stage in stages:
        headline = stage.headline(reports)
        values.update(headline.values)
        if headline.text:
            texts.append(headline.text)
    return values, texts


def parts_of(stages: Sequence[Stage[Any]], reports: Mapping[str, Any], clip: ClipFiles) -> list[ReportPart]:
    """Every stage's part of a clip's report.html, in pipeline order."""
    return [stage.report_part(reports, clip) for stage in stages]


def columns_of(stages: Sequence[Stage[Any]]) -> list[Column]:
    """The index columns the stages declare, in order, each key once."""
    seen: dict[str, Column] = {}
    for stage in stages:
        for column in stage.columns:
            seen.setdefault(column.key, column)
    return list(seen.values())
