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
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from .artifacts import Clips, FileSet, decode_artifacts, encode_artifacts
from .bundle import atomic_write_bytes
from .cache import Cache, file_digest, stage_key
from .config import Settings
from .errors import MocapError
from .motion import Motion
from .registry import get_stage
from .stage import InputFile, Stage, StageContext

__all__ = ["StageRecord", "ClipResult", "run_input", "output_dir_name"]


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
    seconds: float = 0.0
    traceback: str | None = None

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        if data["traceback"] is None:
            del data["traceback"]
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


def _motion_summary(motion: Motion) -> dict[str, Any]:
    return {
        "frames": motion.num_frames,
        "fps": motion.fps,
        "duration_s": motion.duration_s,
        "joints": motion.skeleton.num_joints,
        "units": motion.source.units,
        "up_axis": motion.source.up_axis,
        "format": motion.source.format,
    }


def _summary_from_meta(entry: Mapping[str, Any]) -> dict[str, Any]:
    """The same summary as :func:`_motion_summary`, from a cached clip's metadata."""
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


class _Failure(Exception):
    def __init__(self, stage: str, reason: str, tb: str | None = None) -> None:
        super().__init__(reason)
        self.stage = stage
        self.reason = reason
        self.tb = tb


def _one_line(exc: BaseException) -> str:
    text = str(exc) if isinstance(exc, MocapError) else f"internal error: {type(exc).__name__}: {exc}"
    return " ".join(text.split())


def _run_stage(
    stage: Stage,
    settings: Settings,
    cache: Cache,
    available: dict[str, _Lazy],
    context: StageContext,
    record_warning: Callable[[str], None],
    debug: bool,
) -> tuple[StageRecord, dict[str, _Lazy]]:
    """Run (or load) one stage; returns its record and its outputs as lazy artifacts."""
    config = settings.config_of(stage.name)
    names = stage.inputs_for(config, available)
    missing = [n for n in stage.consumes if n not in available and n in names]
    if missing or not names and stage.consumes:
        want = missing or list(stage.consumes)
        raise _Failure(stage.name, f"stage {stage.name!r} needs {want}; the stages before it produce {sorted(available)}")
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
    meta = cache.load_meta(key)
    if meta is not None:
        for line in meta.get("warnings", []):
            record_warning(line)
        entry: dict[str, Any] = {}

        def load_all() -> dict[str, Any]:
            if not entry:
                bundle = cache.load(key)
                if bundle is None:  # removed or damaged since: compute again
                    entry.update(_compute())
                else:
                    entry.update(decode_artifacts(bundle))
            return entry

        def _compute() -> dict[str, Any]:
            inputs = {n: available[n].get() for n in names}
            return dict(stage.run(inputs, config, context))

        outputs = {
            name: _Lazy(_sub_key(key, name), loader=(lambda n=name: load_all()[n]))
            for name in meta.get("artifacts", {})
        }
        return StageRecord(stage.name, stage.version, key, True, time.perf_counter() - started), outputs

    warnings: list[str] = []

    def warn(line: str) -> None:
        warnings.append(line)
        record_warning(line)

    run_context = StageContext(
        clip=context.clip, input_path=context.input_path, rng=context.rng, warn=warn, progress=context.progress
    )
    try:
        inputs = {n: available[n].get() for n in names}
        produced = dict(stage.run(inputs, config, run_context))
    except _Failure:
        raise
    except MocapError as exc:
        raise _Failure(stage.name, _one_line(exc)) from None
    except Exception as exc:  # a bug in a stage: reported for this clip, the batch goes on
        raise _Failure(stage.name, _one_line(exc), traceback.format_exc() if debug else None) from None
    unexpected = sorted(set(produced) - set(stage.produces))
    if unexpected:
        raise _Failure(stage.name, f"stage {stage.name!r} returned {unexpected}, which it does not declare in produces")
    try:
        cache.store(key, encode_artifacts(produced, {"warnings": warnings, "stage": stage.name}))
    except MocapError as exc:
        record_warning(f"cache: {exc}")
    outputs = {name: _Lazy(_sub_key(key, name), value=value) for name, value in produced.items()}
    return StageRecord(stage.name, stage.version, key, False, time.perf_counter() - started), outputs


def _write_outputs(files: FileSet, folder: Path) -> list[str]:
    written = []
    for name, data in sorted(files.files.items()):
        atomic_write_bytes(folder / name, data, skip_identical=True)
        written.append(name)
    return written


def _rng(seed: int, key: str) -> np.random.Generator:
    return np.random.default_rng([seed, int(key[:16], 16)])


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
    started = time.perf_counter()
    path = Path(path)
    stages = [get_stage(name)() for name in settings.pipeline.stages]
    head = ClipResult(clip=label, input=str(path))
    try:
        digest = file_digest(path)
    except OSError as exc:
        head.status, head.stage, head.reason = "failed", stages[0].name, f"{path}: cannot read ({exc.strerror or exc})"
        head.seconds = time.perf_counter() - started
        return [head]

    first = stages[0]
    context = StageContext(
        clip=label,
        input_path=path,
        rng=_rng(settings.pipeline.seed, digest),
        warn=head.warnings.append,
        progress=progress,
    )
    try:
        if "file" not in first.consumes:
            raise _Failure(first.name, f"the first stage must read the input file; {first.name!r} consumes {list(first.consumes)}")
        record, outputs = _run_stage(
            first, settings, cache, {"file": _Lazy(digest, value=InputFile(path, digest))}, context, head.warnings.append, debug
        )
        head.stages.append(record)
        if "clips" not in outputs:
            raise _Failure(first.name, f"stage {first.name!r} produced no clips")
        clip_meta = cache.load_meta(record.key) if record.cached else None
        if clip_meta is not None:
            clip_entries = clip_meta["artifacts"]["clips"]["meta"]["clips"]
            clip_names = [c["name"] for c in clip_entries]
        else:
            clips: Clips = outputs["clips"].get()
            clip_names = list(clips.names)
    except _Failure as failure:
        head.status, head.stage, head.reason, head.traceback = "failed", failure.stage, failure.reason, failure.tb
        head.seconds = time.perf_counter() - started
        _write_report(out_root / label, head)
        return [head]

    results: list[ClipResult] = []
    clips_lazy = outputs["clips"]
    for index, clip_name in enumerate(clip_names):
        out_name = output_dir_name(label, path, clip_name, len(clip_names))
        result = ClipResult(clip=out_name, input=str(path), stages=list(head.stages), warnings=list(head.warnings))
        clip_started = time.perf_counter()
        available = {"source": _Lazy(_sub_key(clips_lazy.key, clip_name), loader=lambda i=index: clips_lazy.get().motions[i])}
        try:
            for stage in stages[1:]:
                stage_context = StageContext(
                    clip=out_name,
                    input_path=path,
                    rng=_rng(settings.pipeline.seed, available["source"].key),
                    warn=result.warnings.append,
                    progress=progress,
                )
                record, produced = _run_stage(stage, settings, cache, available, stage_context, result.warnings.append, debug)
                result.stages.append(record)
                available.update(produced)
            if "files" in available:
                folder = out_root / out_name
                result.outputs = _write_outputs(available["files"].get(), folder)
            if clip_meta is not None:
                result.motion = _summary_from_meta(clip_entries[index])
            else:
                result.motion = _motion_summary(clips_lazy.get().motions[index])
        except _Failure as failure:
            result.status, result.stage, result.reason, result.traceback = "failed", failure.stage, failure.reason, failure.tb
        except MocapError as exc:
            result.status, result.stage, result.reason = "failed", "output", _one_line(exc)
        except OSError as exc:
            result.status, result.stage, result.reason = "failed", "output", f"{out_root / out_name}: {exc.strerror or exc}"
        result.seconds = head.seconds + (time.perf_counter() - clip_started) + (clip_started - started if index == 0 else 0.0)
        _write_report(out_root / out_name, result)
        results.append(result)
    return results


def _write_report(folder: Path, result: ClipResult) -> None:
    try:
        atomic_write_bytes(folder / "report.json", json.dumps(result.to_json(), indent=2).encode("utf-8"), durable=False)
    except OSError:
        pass  # the summary still carries the result


def results_from_json(items: list[Mapping[str, Any]]) -> list[ClipResult]:
    out = []
    for item in items:
        data = dict(item)
        data["stages"] = [StageRecord(**s) for s in data.get("stages", [])]
        out.append(ClipResult(**data))
    return out

