"""Run the configured stages on one input file, with the cache, and write its outputs.

For each stage the runner computes the key from the stage's name, version, canonical config,
fingerprint and the keys of the artifacts it reads. A key found in the cache is not recomputed, and
its inputs are not even loaded: artifacts are loaded lazily, only when a stage that must run reads
them. The first stage (``import``) yields one or more clips; each clip then runs through the rest.
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

from .artifacts import FileSet, decode_artifacts, encode_artifacts
from .bundle import atomic_write_bytes
from .cache import Cache, stage_key
from .config import Settings
from .errors import MocapError
from .registry import get_stage
from .report_html import clip_page, timeline_from_json
from .stage import InputFile, Stage, StageContext

__all__ = ["StageRecord", "ClipResult", "run_input", "run_input_if_cached", "output_dir_name", "readable_json"]


_TIMELINE = "preview/timeline.json"  # the preview stage's series, plotted in report.html


@dataclass
class StageRecord:
    name: str
    version: str
    key: str
    cached: bool
    seconds: float


@dataclass
class ClipResult:
    """What happened to one clip (or to a file that failed before its clips were known)."""

    clip: str
    input: str
    status: str = "ok"  # "ok" or "failed"
    stage: str | None = None  # the stage that failed
    reason: str | None = None  # one line
    stages: list[StageRecord] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    motion: dict[str, Any] = field(default_factory=dict)
    reports: dict[str, Any] = field(default_factory=dict)  # e.g. "tracking": {...} from the track stage
    seconds: float = 0.0
    traceback: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The result as JSON values. Shallow: the lists and reports are shared, not copied
        (``dataclasses.asdict`` deep-copies every value, which was most of a cached clip's time)."""
        data = {name: getattr(self, name) for name in self.__dataclass_fields__ if name != "reports"}
        data["stages"] = [vars(record).copy() for record in self.stages]
        if data["traceback"] is None:
            del data["traceback"]
        data.update(self.reports)
        return data


class _Lazy:
    """An artifact known by its key; its value is loaded from the cache on first use."""

    def __init__(self, key: str, loader: Callable[[], Any] | None = None, value: Any = None) -> None:
        self.key = key
        self._loader = loader
        self._value = value
        self._loaded = loader is None

    def get(self) -> Any:
        if not self._loaded and self._loader is not None:
            self._value = self._loader()
            self._loaded = True
        return self._value


def _sub_key(key: str, name: str) -> str:
    return hashlib.sha256(f"{key}/{name}".encode()).hexdigest()


def output_dir_name(label: str, path: Path, clip: str, clip_count: int) -> str:
    """The folder name of a clip under OUT: the input's label, plus ``@take`` for multi-clip files."""
    if clip_count == 1:
        return label
    suffix = clip[len(path.stem) :] if clip.startswith(path.stem) else f"@{clip}"
    return f"{label}{suffix}"


def _summary_from_meta(entry: Mapping[str, Any]) -> dict[str, Any]:
    """Frames, fps, duration, joints, units of a clip, from its metadata in the import entry."""
    frame_time = Fraction(entry["frame_time_s"])
    frames = int(entry["frames"])
    return {
        "frames": frames,
        "fps": float(1 / frame_time),
        "duration_s": float((frames - 1) * frame_time),
        "joints": len(entry["joints"]),
        "units": entry["source"]["units"],
        "up_axis": entry["source"]["up_axis"],
        "format": entry["source"]["format"],
    }


class _NotCached(Exception):
    """A stage's entry is not in the cache, in a run that only loads (``cached_only``)."""


class _Failure(Exception):
    def __init__(self, stage: str, reason: str, tb: str | None = None) -> None:
        super().__init__(reason)
        self.stage = stage
        self.reason = reason
        self.tb = tb


def _one_line(exc: BaseException) -> str:
    text = str(exc) if isinstance(exc, MocapError) else f"internal error: {type(exc).__name__}: {exc}"
    return " ".join(text.split())


@dataclass
class _Outcome:
    """One stage's result: its record, its outputs as lazy artifacts, and its cache entry's meta."""

    record: StageRecord
    outputs: dict[str, _Lazy]
    meta: Mapping[str, Any]


def _run_stage(
    stage: Stage,
    settings: Settings,
    cache: Cache,
    available: dict[str, _Lazy],
    context: StageContext,
    debug: bool,
    cached_only: bool = False,
) -> _Outcome:
    """Run (or load) one stage. ``context.warn`` receives its warnings, replayed from the cache on a hit."""
    config = settings.config_of(stage.name)
    names = stage.inputs_for(config, available)
    missing = [n for n in names if n not in available]
    if missing or (stage.consumes and not names):
        raise _Failure(stage.name, f"stage {stage.name!r} needs {missing or list(stage.consumes)}; "
                                   f"the stages before it produce {sorted(available)}")
    try:
        fingerprint = dict(stage.fingerprint(config, context))
    except MocapError as exc:
        raise _Failure(stage.name, _one_line(exc)) from None
    key = stage_key(
        stage.name,
        stage.version,
        settings.canonical_config(stage.name),
        {**{n: available[n].key for n in names}, **{f"+{k}": v for k, v in fingerprint.items()}},
    )
    started = time.perf_counter()
    run_context = replace(context, seed_key=key)

    def compute() -> dict[str, Any]:
        try:
            inputs = {n: available[n].get() for n in names}
            return dict(stage.run(inputs, config, run_context))
        except _Failure:
            raise
        except MocapError as exc:
            raise _Failure(stage.name, _one_line(exc)) from None
        except Exception as exc:  # a bug in a stage: reported for this clip, the batch goes on
            raise _Failure(stage.name, _one_line(exc), traceback.format_exc() if debug else None) from None

    meta = cache.load_meta(key)
    if meta is None and cached_only:
        raise _NotCached(stage.name)
    if meta is not None:
        for line in meta.get("warnings", []):
            context.warn(line)
        entry: dict[str, Any] = {}

        def load_all() -> dict[str, Any]:
            if not entry:
                bundle = cache.load(key)
                entry.update(compute() if bundle is None else decode_artifacts(bundle))  # gone since: recompute
            return entry

        outputs = {name: _Lazy(_sub_key(key, name), loader=lambda n=name: load_all()[n]) for name in meta.get("artifacts", {})}
        return _Outcome(StageRecord(stage.name, stage.version, key, True, time.perf_counter() - started), outputs, meta)

    warnings: list[str] = []

    def warn(line: str) -> None:
        warnings.append(line)
        context.warn(line)

    run_context = replace(run_context, warn=warn)
    produced = compute()
    unexpected = sorted(set(produced) - set(stage.produces))
    if unexpected:
        raise _Failure(stage.name, f"stage {stage.name!r} returned {unexpected}, which it does not declare in produces")
    bundle = encode_artifacts(produced, {"warnings": warnings, "stage": stage.name})
    try:
        cache.store(key, bundle)
    except MocapError as exc:
        context.warn(f"cache: {exc}")
    outputs = {name: _Lazy(_sub_key(key, name), value=value) for name, value in produced.items()}
    return _Outcome(StageRecord(stage.name, stage.version, key, False, time.perf_counter() - started), outputs, bundle.meta)


def _outputs_current(folder: Path, files_key: str) -> list[str] | None:
    """The output names when OUT/<clip> already holds exactly what ``files_key`` names, untouched
    since it was written (size and modification time as recorded in its report.json)."""
    try:
        previous = json.loads((folder / "report.json").read_bytes())
        state = previous["output_state"]
        if state["files_key"] != files_key:
            return None
        for name, (size, mtime_ns) in state["files"].items():
            stat = (folder / name).stat()
            if stat.st_size != size or stat.st_mtime_ns != mtime_ns:
                return None
        return sorted(state["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_outputs(files: FileSet, folder: Path) -> dict[str, list[int]]:
    """Write every file atomically (leaving identical ones untouched); returns name -> [size, mtime_ns]."""
    state = {}
    for name, data in sorted(files.files.items()):
        atomic_write_bytes(folder / name, data, skip_identical=True)
        stat = (folder / name).stat()
        state[name] = [stat.st_size, stat.st_mtime_ns]
    return state


def run_input(
    path: Path,
    settings: Settings,
    cache: Cache,
    out_root: Path,
    label: str,
    *,
    debug: bool = False,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> list[ClipResult]:
    """Run the pipeline on one input file; writes OUT/<clip>/ and returns one result per clip."""
    return _run_input_stages(path, settings, cache, out_root, label, debug, progress, cached_only=False)


def run_input_if_cached(path: Path, settings: Settings, cache: Cache, out_root: Path, label: str) -> list[ClipResult] | None:
    """:func:`run_input` when every stage of every clip is in the cache (nothing is computed, the
    outputs are written from it), else ``None``: what a batch does before it starts workers."""
    if cache.root is None:
        return None
    try:
        return _run_input_stages(path, settings, cache, out_root, label, False, lambda done, total: None, cached_only=True)
    except _NotCached:
        return None


def _run_input_stages(
    path: Path,
    settings: Settings,
    cache: Cache,
    out_root: Path,
    label: str,
    debug: bool,
    progress: Callable[[int, int], None],
    cached_only: bool,
) -> list[ClipResult]:
    started = time.perf_counter()
    path = Path(path)
    stages = [get_stage(name)() for name in settings.pipeline.stages]
    head = ClipResult(clip=label, input=str(path))

    def fail(result: ClipResult, stage: str, reason: str, tb: str | None = None) -> None:
        result.status, result.stage, result.reason, result.traceback = "failed", stage, reason, tb

    try:
        digest = cache.digest(path)
    except OSError as exc:
        fail(head, stages[0].name, f"{path}: cannot read ({exc.strerror or exc})")
        head.seconds = time.perf_counter() - started
        return [head]

    first = stages[0]
    base = StageContext(clip=label, input_path=path, warn=head.warnings.append, progress=progress, seed=settings.pipeline.seed)
    try:
        if "file" not in first.consumes:
            raise _Failure(first.name, f"the first stage must read the input file; {first.name!r} consumes {list(first.consumes)}")
        outcome = _run_stage(first, settings, cache, {"file": _Lazy(digest, value=InputFile(path, digest))}, base, debug, cached_only)
        head.stages.append(outcome.record)
        if "clips" not in outcome.outputs:
            raise _Failure(first.name, f"stage {first.name!r} produced no clips")
        clip_entries = outcome.meta["artifacts"]["clips"]["meta"]["clips"]
    except _Failure as failure:
        fail(head, failure.stage, failure.reason, failure.tb)
        head.seconds = time.perf_counter() - started
        _write_report(out_root / label, head)
        return [head]

    results: list[ClipResult] = []
    clips = outcome.outputs["clips"]
    shared_seconds = time.perf_counter() - started
    for index, entry in enumerate(clip_entries):
        clip_started = time.perf_counter()
        out_name = output_dir_name(label, path, entry["name"], len(clip_entries))
        result = ClipResult(clip=out_name, input=str(path), stages=list(head.stages), warnings=list(head.warnings),
                            motion=_summary_from_meta(entry))
        available = {"source": _Lazy(_sub_key(clips.key, entry["name"]), loader=lambda i=index: clips.get().motions[i])}
        output_state: dict[str, Any] | None = None
        timeline: bytes | None = None
        try:
            for stage in stages[1:]:
                context = replace(base, clip=out_name, warn=result.warnings.append)
                step = _run_stage(stage, settings, cache, available, context, debug, cached_only)
                result.stages.append(step.record)
                available.update(step.outputs)
                for name, entry in step.meta.get("artifacts", {}).items():
                    if entry["kind"] == "report":  # JSON kept in the entry's metadata: no load needed
                        result.reports[name] = entry["meta"]["data"]
            if "files" in available:
                folder = out_root / out_name
                files = available["files"]
                current = _outputs_current(folder, files.key)
                if current is not None:
                    result.outputs = current
                    output_state = json.loads((folder / "report.json").read_bytes())["output_state"]
                    if _TIMELINE in current:
                        timeline = (folder / _TIMELINE).read_bytes()
                else:
                    written = _write_outputs(files.get(), folder)
                    result.outputs = sorted(written)
                    output_state = {"files_key": files.key, "files": written}
                    timeline = files.get().files.get(_TIMELINE)
        except _Failure as failure:
            fail(result, failure.stage, failure.reason, failure.tb)
        except MocapError as exc:
            fail(result, "output", _one_line(exc))
        except OSError as exc:
            fail(result, "output", f"{out_root / out_name}: {exc.strerror or exc}")
        result.seconds = (time.perf_counter() - clip_started) + (shared_seconds if index == 0 else 0.0)
        _write_report(out_root / out_name, result, output_state, timeline)
        results.append(result)
    return results


def _write_report(folder: Path, result: ClipResult, output_state: Mapping[str, Any] | None = None,
                  timeline: bytes | None = None) -> None:
    """report.json, and report.html beside it (with the plots of the preview's ``timeline`` when
    it made one)."""
    data = result.to_json()
    if output_state is not None:
        data["output_state"] = output_state
    try:
        atomic_write_bytes(folder / "report.json", readable_json(data).encode("utf-8"), durable=False)
        page = clip_page(data, timeline_from_json(timeline) if timeline else None)
        atomic_write_bytes(folder / "report.html", page.encode("utf-8"), durable=False, skip_identical=True)
    except OSError:
        pass  # the summary still carries the result


def readable_json(value: Any, depth: int = 2, _level: int = 0) -> str:
    """JSON text indented two spaces for the first ``depth`` levels of objects and arrays, each
    deeper value on one line. Reads like ``json.dumps(indent=2)`` where it matters, but deeper
    values go through json's C encoder (``indent`` alone makes json use its Python one, ten times
    slower)."""
    pad = "  " * _level
    if _level < depth and isinstance(value, Mapping) and value:
        items = [f"{pad}  {json.dumps(str(key))}: {readable_json(item, depth, _level + 1)}" for key, item in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if _level < depth and isinstance(value, list | tuple) and value:
        items = [f"{pad}  {readable_json(item, depth, _level + 1)}" for item in value]
        return "[\n" + ",\n".join(items) + f"\n{pad}]"
    return json.dumps(value)


def results_from_json(items: list[Mapping[str, Any]]) -> list[ClipResult]:
    out = []
    for item in items:
        data = dict(item)
        data["stages"] = [StageRecord(**s) for s in data.get("stages", [])]
        known = {f for f in ClipResult.__dataclass_fields__}
        data["reports"] = {k: data.pop(k) for k in list(data) if k not in known}
        data.pop("output_state", None)
        out.append(ClipResult(**data))
    return out
