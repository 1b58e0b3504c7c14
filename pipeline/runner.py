"""Run the configured stages on one input file, with the cache, and write its outputs.

For each stage the runner computes the key from the stage's name, version, canonical config,
fingerprint and the keys of the artifacts it reads. A key found in the cache is not recomputed, and
its inputs are not even loaded: artifacts are loaded lazily, only when a stage that must run reads
them. The first stage (``import``) yields one or more clips; each clip then runs through the rest.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import json
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

from .artifacts import FileSet, decode_artifacts, encode_artifacts
from .assets import digests
from .bundle import atomic_write_bytes
from .cache import Cache, stage_key
from .config import Settings
from .errors import InfrastructureError, MocapError
from .kinds import check_outputs
from .names import safe_component, unique_components
from .registry import get_stage
from .report_html import clip_page
from .reporting import ClipFiles, parts_of
from .stage import InputFile, Stage, StageContext

__all__ = ["StageRecord", "ClipResult", "FailureKind", "prepare_stages", "run_input", "run_input_if_cached", "clip_folder_names", "write_report", "readable_json"]



#: Why a clip failed: ``input`` (the file or its settings), ``crash`` (native code died or the
#: clip ran past its time limit), ``infrastructure`` (worth a retry: a full disk, a lost
#: scheduler) or ``internal`` (a bug in mocap or a plug-in).
FailureKind = str

#: Events a run reports as it goes (``run_input(events=...)``): ``{"kind": "clip", "clip": name}``
#: when a clip starts, ``{"kind": "stage", "clip": name, "stage": stage}`` before each stage runs
#: or loads, ``{"kind": "result", "result": {...}}`` when a clip's result is final.
Events = Callable[[dict[str, Any]], None]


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

    clip: str  # the clip's folder under OUT
    input: str
    take: str | None = None  # the clip's name as the file has it
    status: str = "ok"  # "ok" or "failed"
    stage: str | None = None  # the stage that failed
    reason: str | None = None  # one line
    kind: FailureKind | None = None  # why it failed (see FailureKind)
    stages: list[StageRecord] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    motion: dict[str, Any] = field(default_factory=dict)
    reports: dict[str, Any] = field(default_factory=dict)  # the stages' reports by artifact name, as report.json has them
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


def clip_folder_names(label: str, path: Path, clips: list[str]) -> list[str]:
    """The folder name of each clip of an input under OUT: the input's label, plus ``@take`` for
    a file of several clips; every name a safe path component (:mod:`.names`), unique."""
    if len(clips) == 1:
        return [label]
    names = [f"{label}{clip[len(path.stem):]}" if clip.startswith(f"{path.stem}@") else f"{label}@{clip}" for clip in clips]
    return unique_components(names)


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
    def __init__(self, stage: str, reason: str, tb: str | None = None, kind: FailureKind = "input") -> None:
        super().__init__(reason)
        self.stage = stage
        self.reason = reason
        self.tb = tb
        self.kind = kind


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, MocapError):
        text = str(exc)
    elif isinstance(exc, MemoryError):
        text = "ran out of memory"
    else:
        text = f"internal error: {type(exc).__name__}: {exc}"
    return " ".join(text.split())


def failure_kind(exc: BaseException) -> FailureKind:
    """What an exception that failed a clip says about the failure."""
    if isinstance(exc, InfrastructureError) or (isinstance(exc, OSError) and exc.errno in _RETRY_ERRNOS):
        return "infrastructure"
    if isinstance(exc, MemoryError):
        return "crash"
    return "input" if isinstance(exc, MocapError) else "internal"


_RETRY_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.ESTALE, errno.ETIMEDOUT, errno.ENETDOWN, errno.ENETUNREACH}


@dataclass
class _Outcome:
    """One stage's result: its record, its outputs as lazy artifacts, and its cache entry's meta."""

    record: StageRecord
    outputs: dict[str, _Lazy]
    meta: Mapping[str, Any]


def _run_stage(
    stage: Stage[Any],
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
        assets = digests(stage.assets(config).items())
    except MocapError as exc:
        raise _Failure(stage.name, _one_line(exc), kind=failure_kind(exc)) from None
    key = stage_key(
        stage.name,
        stage.version,
        settings.canonical_config(stage.name),
        {**{n: available[n].key for n in names}, **{f"+{k}": v for k, v in fingerprint.items()}, **{f"@{k}": v for k, v in assets.items()}},
    )
    started = time.perf_counter()
    run_context = replace(context, seed_key=key)

    def compute() -> dict[str, Any]:
        try:
            inputs = {n: available[n].get() for n in names}
            outputs = dict(stage.run(inputs, config, run_context))
            check_outputs(stage.name, outputs)
            return outputs
        except _Failure:
            raise
        except MocapError as exc:
            raise _Failure(stage.name, _one_line(exc), kind=failure_kind(exc)) from None
        except Exception as exc:  # a bug in a stage: reported for this clip, the batch goes on
            raise _Failure(stage.name, _one_line(exc), traceback.format_exc() if debug else None, failure_kind(exc)) from None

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

        def loader(name: str) -> Callable[[], Any]:
            return lambda: load_all()[name]

        outputs = {name: _Lazy(_sub_key(key, name), loader=loader(name)) for name in meta.get("artifacts", {})}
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
    events: Events = lambda event: None,
) -> list[ClipResult]:
    """Run the pipeline on one input file; writes OUT/<clip>/ and returns one result per clip.
    ``events`` hears what happens as it happens (see :data:`Events`)."""
    return _run_input_stages(path, settings, cache, out_root, label, debug, progress, cached_only=False, events=events)


def _clip_motion(clips: _Lazy, index: int) -> Any:
    """The ``index``-th motion of an import stage's clips."""
    return clips.get().motions[index]


def prepare_stages(settings: Settings) -> None:
    """Every stage of the pipeline loads what its clips share (:meth:`Stage.prepare`), in this process."""
    for name in settings.pipeline.stages:
        get_stage(name)().prepare(settings.config_of(name))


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
    events: Events = lambda event: None,
) -> list[ClipResult]:
    started = time.perf_counter()
    path = Path(path)
    label = safe_component(label)
    stages = [get_stage(name)() for name in settings.pipeline.stages]
    head = ClipResult(clip=label, input=str(path))

    def fail(result: ClipResult, stage: str, reason: str, tb: str | None = None, kind: FailureKind = "input") -> None:
        result.status, result.stage, result.reason, result.traceback, result.kind = "failed", stage, reason, tb, kind

    def finished(result: ClipResult) -> ClipResult:
        events({"kind": "result", "result": result.to_json()})
        return result

    events({"kind": "clip", "clip": label})
    try:
        digest = cache.digest(path)
    except OSError as exc:
        fail(head, stages[0].name, f"{path}: cannot read ({exc.strerror or exc})", kind=failure_kind(exc))
        head.seconds = time.perf_counter() - started
        return [finished(head)]

    first = stages[0]
    base = StageContext(clip=label, input_path=path, warn=head.warnings.append, progress=progress, seed=settings.pipeline.seed)
    try:
        if "file" not in first.consumes:
            raise _Failure(first.name, f"the first stage must read the input file; {first.name!r} consumes {list(first.consumes)}")
        events({"kind": "stage", "clip": label, "stage": first.name})
        outcome = _run_stage(first, settings, cache, {"file": _Lazy(digest, value=InputFile(path, digest))}, base, debug, cached_only)
        head.stages.append(outcome.record)
        if "clips" not in outcome.outputs:
            raise _Failure(first.name, f"stage {first.name!r} produced no clips")
        clip_entries = outcome.meta["artifacts"]["clips"]["meta"]["clips"]
    except _Failure as failure:
        fail(head, failure.stage, failure.reason, failure.tb, failure.kind)
        head.seconds = time.perf_counter() - started
        write_report(out_root / label, head, stages=stages)
        return [finished(head)]

    results: list[ClipResult] = []
    clips = outcome.outputs["clips"]
    shared_seconds = time.perf_counter() - started
    folders = clip_folder_names(label, path, [str(entry["name"]) for entry in clip_entries])
    for index, (entry, out_name) in enumerate(zip(clip_entries, folders)):
        clip_started = time.perf_counter()
        if index:
            events({"kind": "clip", "clip": out_name})
        result = ClipResult(clip=out_name, input=str(path), take=str(entry["name"]), stages=list(head.stages),
                            warnings=list(head.warnings), motion=_summary_from_meta(entry))
        available = {"source": _Lazy(_sub_key(clips.key, f"{index}/{entry['name']}"), loader=functools.partial(_clip_motion, clips, index))}
        output_state: dict[str, Any] | None = None
        try:
            for stage in stages[1:]:
                context = replace(base, clip=out_name, warn=result.warnings.append)
                events({"kind": "stage", "clip": out_name, "stage": stage.name})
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
                else:
                    written = _write_outputs(files.get(), folder)
                    result.outputs = sorted(written)
                    output_state = {"files_key": files.key, "files": written}
        except _Failure as failure:
            fail(result, failure.stage, failure.reason, failure.tb, failure.kind)
        except MocapError as exc:
            fail(result, "output", _one_line(exc), kind=failure_kind(exc))
        except OSError as exc:
            fail(result, "output", f"{out_root / out_name}: {exc.strerror or exc}", kind=failure_kind(exc))
        result.seconds = (time.perf_counter() - clip_started) + (shared_seconds if index == 0 else 0.0)
        write_report(out_root / out_name, result, output_state, stages=stages)
        results.append(finished(result))
    return results


def write_report(folder: Path, result: ClipResult, output_state: Mapping[str, Any] | None = None, *, stages: Sequence[Stage[Any]] = ()) -> None:
    """report.json, and report.html beside it with the ``stages``' parts (read from the clip's
    files, already written in ``folder``). A report that cannot be written adds a warning to
    ``result``; the summary still carries the result."""
    data = result.to_json()
    if output_state is not None:
        data["output_state"] = output_state
    target = folder / "report.json"
    try:
        atomic_write_bytes(target, readable_json(data).encode("utf-8"), durable=False)
        target = folder / "report.html"
        page = clip_page(data, parts_of(stages, result.reports, ClipFiles(outputs=list(result.outputs), read=functools.partial(_read_output, folder))))
        atomic_write_bytes(target, page.encode("utf-8"), durable=False, skip_identical=True)
    except OSError as exc:
        result.warnings.append(f"report: cannot write {target} ({exc.strerror or exc})")


def _read_output(folder: Path, name: str) -> bytes | None:
    try:
        return (folder / name).read_bytes()
    except OSError:
        return None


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
