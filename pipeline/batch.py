"""Batches: find the inputs, give each a unique output name, run them on N worker processes.

One bad file never stops a batch: each input's failure is recorded (file, stage, one-line reason)
in its report.json and in OUT/summary.json, and the batch goes on.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bundle import atomic_write_bytes
from .cache import Cache
from .config import Settings, load_settings
from .errors import MocapError, UsageError
from .isolation import Child, ChildPool, Death, run_child
from .names import safe_component
from .registry import format_for_path, get_stage, readable_extensions
from .report_html import index_page
from .reporting import columns_of, headline_of
from .runner import ClipResult, prepare_stages, readable_json, results_from_json, run_input, run_input_if_cached, write_report
from .stage import Stage

__all__ = ["collect_inputs", "assign_labels", "shard_of", "shard_inputs", "summary_name", "index_name", "BatchResult", "run_batch"]


def collect_inputs(items: Sequence[str | Path]) -> list[Path]:
    """Input files from files and folders (searched recursively for readable extensions), sorted."""
    extensions = set(readable_extensions())
    found: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            for root, dirs, files in os.walk(path):
                dirs[:] = sorted(d for d in dirs if not d.startswith("."))
                found.extend(Path(root) / f for f in sorted(files) if Path(f).suffix.lower() in extensions and not f.startswith("."))
        elif path.is_file():
            found.append(path)
        else:
            raise UsageError(f"{path}: no such file or folder")
    unique: list[Path] = []
    seen: set[Path] = set()
    for path in found:
        resolved = path.resolve()
        if resolved not in seen:
            seen.add(resolved)
            unique.append(path)
    return unique


def assign_labels(paths: Sequence[Path]) -> list[str]:
    """A unique output folder name per input: its stem, with its parent folders' names in front
    when two inputs share a stem (``walks/a.bvh`` and ``runs/a.bvh`` -> ``walks_a``, ``runs_a``)."""
    labels = [safe_component(p.stem) for p in paths]
    depth = 1
    while len(set(labels)) < len(labels) and depth < 8:
        counts = {label: labels.count(label) for label in labels}
        labels = [
            safe_component("_".join([*p.resolve().parent.parts[-depth:], p.stem])) if counts[label] > 1 else label
            for p, label in zip(paths, labels)
        ]
        depth += 1
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}-{seen[label]}")
    return out


def shard_of(label: str, count: int) -> int:
    """The shard (0-based, of ``count``) an input belongs to, from a hash of its output label: the
    same on every machine that sees the same input tree, whatever the folder is mounted as."""
    return int.from_bytes(hashlib.sha256(label.encode("utf-8")).digest()[:8], "big") % count


def shard_inputs(inputs: Sequence[Path], shard: tuple[int, int] | None) -> tuple[list[Path], list[str]]:
    """The inputs of shard ``(I, N)`` (all of them for ``None``) and their output labels, which
    come from every input, so that shards name their outputs alike."""
    labels = assign_labels(inputs)
    if shard is None:
        return list(inputs), labels
    chosen = [k for k, label in enumerate(labels) if shard_of(label, shard[1]) == shard[0] - 1]
    return [inputs[k] for k in chosen], [labels[k] for k in chosen]


def index_name(shard: tuple[int, int] | None) -> str:
    """``index.html``, or ``index-shard-I-of-N.html`` for one shard of a run."""
    return "index.html" if shard is None else f"index-shard-{shard[0]}-of-{shard[1]}.html"


def summary_name(shard: tuple[int, int] | None) -> str:
    """``summary.json``, or ``summary-shard-I-of-N.json`` for one shard of a run."""
    return "summary.json" if shard is None else f"summary-shard-{shard[0]}-of-{shard[1]}.json"


@dataclass
class BatchResult:
    clips: list[ClipResult]
    inputs: int
    seconds: float
    stages: Sequence[Stage[Any]] = ()  # the pipeline's, for the clips' headline figures

    @property
    def failed(self) -> list[ClipResult]:
        return [c for c in self.clips if c.status != "ok"]

    @property
    def exit_status(self) -> int:
        """0 when every clip succeeded; 3 when one failed in a way worth a retry (infrastructure);
        else 4 when one failed on a bug (internal error); else 1."""
        kinds = {c.kind for c in self.failed}
        if not kinds:
            return 0
        return 3 if "infrastructure" in kinds else 4 if "internal" in kinds else 1

    def metrics(self, clip: ClipResult) -> dict[str, Any]:
        """A clip's line of summary.json and index.html: frames and rate, every stage's headline
        values (:mod:`.reporting`), the warnings counted."""
        values, _ = headline_of(self.stages, clip.reports)
        return {"frames": clip.motion.get("frames"), "fps": clip.motion.get("fps"), **values, "warnings": len(clip.warnings)}

    def summary(self) -> dict[str, Any]:
        from . import __version__

        cached = sum(1 for c in self.clips for s in c.stages if s.cached)
        computed = sum(1 for c in self.clips for s in c.stages if not s.cached)
        return {
            "mocap_version": __version__,
            "inputs": self.inputs,
            "clips": len(self.clips),
            "succeeded": len(self.clips) - len(self.failed),
            "failed": len(self.failed),
            "seconds": round(self.seconds, 6),
            "stage_runs": {"cached": cached, "computed": computed},
            "failures": [{"file": c.input, "clip": c.clip, "take": c.take, "stage": c.stage, "reason": c.reason, "kind": c.kind}
                         for c in self.failed],
            "results": [
                {
                    "clip": c.clip,
                    "input": c.input,
                    "take": c.take,
                    "status": c.status,
                    "stage": c.stage,
                    "reason": c.reason,
                    "seconds": round(c.seconds, 6),
                    "outputs": [f"{c.clip}/{o}" for o in c.outputs],
                    "cached_stages": [s.name for s in c.stages if s.cached],
                    "metrics": self.metrics(c),
                }
                for c in self.clips
            ],
        }


@functools.lru_cache(maxsize=8)
def _settings(config_files: tuple[str, ...], overrides: tuple[str, ...]) -> Settings:
    """The run's settings, loaded once per worker process (not once per task)."""
    return load_settings([Path(p) for p in config_files], list(overrides))


@functools.lru_cache(maxsize=8)
def _prepared(config_files: tuple[str, ...], overrides: tuple[str, ...]) -> None:
    """The stages' shared loads (:func:`~.runner.prepare_stages`), once per worker process."""
    prepare_stages(_settings(config_files, overrides))


#: The default of ``--clip-timeout``: generous, for the longest clips on a slow machine.
DEFAULT_CLIP_TIMEOUT_S = 3600.0


class _InputRun:
    """One input run in a child process (:mod:`.isolation`): the results its messages bring, and
    the failure of the clip it was on when it died."""

    def __init__(self, path: Path, label: str, out_root: Path, on_result: Callable[[ClipResult], None]) -> None:
        self.path, self.label, self.out_root, self.on_result = path, label, out_root, on_result
        self.results: list[ClipResult] = []
        self.clip = label
        self.stage: str | None = None
        self.error: dict[str, Any] | None = None

    def message(self, child: Child, message: dict[str, Any]) -> None:
        kind = message.get("kind")
        if kind == "clip":
            self.clip, self.stage = str(message["clip"]), None
            child.restart_clock()
        elif kind == "stage":
            self.stage = str(message["stage"])
        elif kind == "result":
            (result,) = results_from_json([message["result"]])
            self.results.append(result)
            self.stage = None
            self.on_result(result)
        elif kind == "error":
            self.error = message

    def finish(self, child: Child, debug: bool) -> list[ClipResult]:
        """Every result of the input: those it sent, and a failure for a death or an error."""
        if child.death is None and self.error is None:
            return self.results
        stage = self.stage or "import"
        if child.death is not None:
            reason, kind = reader_crash_reason(self.path, stage, child.death), "crash"
        else:
            reason, kind = f"internal error: {self.error['error']}", "internal"  # type: ignore[index]
        if self.results and self.results[-1].clip == self.clip:
            self.results.pop()  # a result for the clip it died on is not final
        failed = ClipResult(clip=self.clip, input=str(self.path), status="failed", stage=stage, reason=" ".join(reason.split()), kind=kind,
                            traceback=self.error.get("traceback") if (self.error and debug) else None)
        write_report(self.out_root / self.clip, failed)
        self.results.append(failed)
        self.on_result(failed)
        return self.results


def reader_crash_reason(path: Path, stage: str, death: Death) -> str:
    """How a child died, said for the stage it was in: ``the FBX reader crashed (SIGSEGV)`` while
    importing, else ``crashed (SIGSEGV)``, ``was killed (SIGKILL; out of memory?)``..."""
    if stage != "import":
        return death.describe()
    try:
        reader = f"the {format_for_path(path).name.upper()} reader"
    except MocapError:
        reader = "the reader"
    return f"{reader} {death.describe()}"


def _input_work(path: Path, label: str, settings: Settings, cache: Cache, out_root: Path, debug: bool) -> Callable[[Callable[[dict[str, Any]], None]], None]:
    def work(send: Callable[[dict[str, Any]], None]) -> None:
        run_input(path, settings, cache, out_root, label, debug=debug, events=send)

    return work


def _worker(
    path: str, label: str, config_files: list[str], overrides: list[str], cache_root: str | None, out_root: str, debug: bool,
    timeout_s: float | None,
) -> str:
    """One input as a Dask task: run in a child process of the worker (a native crash takes down
    the child, not the worker); the results go back as JSON text (nothing is pickled back)."""
    settings = _settings(tuple(config_files), tuple(overrides))
    _prepared(tuple(config_files), tuple(overrides))
    cache = Cache(Path(cache_root) if cache_root else None)
    tracker = _InputRun(Path(path), label, Path(out_root), lambda result: None)
    child = run_child(_input_work(Path(path), label, settings, cache, Path(out_root), debug), timeout_s=timeout_s, on_message=tracker.message)
    return json.dumps([r.to_json() for r in tracker.finish(child, debug)])


def _run_local(
    pending: Sequence[tuple[Path, str]],
    settings: Settings,
    cache: Cache,
    out_root: Path,
    jobs: int,
    debug: bool,
    timeout_s: float | None,
    on_result: Callable[[ClipResult], None],
) -> dict[str, list[ClipResult]]:
    """Each input in a child process of its own, up to ``jobs`` at once."""
    gathered: dict[str, list[ClipResult]] = {}
    pool = ChildPool(jobs)
    queue = list(pending)
    try:
        while queue or pool.running:
            while queue and not pool.full:
                path, label = queue.pop(0)
                tracker = _InputRun(path, label, out_root, on_result)
                pool.start(_input_work(path, label, settings, cache, out_root, debug), timeout_s=timeout_s, tag=tracker)
            for child, message in pool.events():
                tracker = child.tag
                if message is not None:
                    tracker.message(child, message)
                else:
                    gathered[tracker.label] = tracker.finish(child, debug)
    except BaseException:
        pool.stop()
        raise
    return gathered


def _run_dask(
    arguments: list[tuple[Any, ...]],
    pending: Sequence[tuple[Path, str]],
    jobs: int,
    scheduler: str | None,
    on_result: Callable[[ClipResult], None],
) -> dict[str, list[ClipResult]]:
    """One task per input on a Dask cluster; each input's results by its label."""
    from distributed import as_completed as dask_completed

    from .dask_executor import dask_client

    gathered: dict[str, list[ClipResult]] = {}
    with dask_client(scheduler, jobs) as client:
        # Tasks are idempotent (outputs are renamed into place, the cache is content-addressed):
        # one whose worker dies is run again elsewhere, up to the scheduler's allowed failures.
        futures = {client.submit(_worker, *args, key=f"mocap-{label}-{i}", pure=False, retries=2): (path, label)
                   for i, (args, (path, label)) in enumerate(zip(arguments, pending))}
        for future in dask_completed(futures):
            path, label = futures[future]
            try:
                results = results_from_json(json.loads(future.result()))
            except Exception as exc:  # a task that failed for good: that input failed, the batch goes on
                results = [ClipResult(clip=label, input=str(path), status="failed", stage="worker", kind="infrastructure",
                                      reason=f"worker failed: {type(exc).__name__}: {exc}")]
            gathered[label] = results
            for result in results:
                on_result(result)
    return gathered


def run_batch(
    inputs: Sequence[Path],
    settings: Settings,
    cache: Cache,
    out_root: Path,
    *,
    jobs: int = 1,
    config_files: Iterable[Path] = (),
    overrides: Iterable[str] = (),
    debug: bool = False,
    on_result: Callable[[ClipResult], None] = lambda r: None,
    shard: tuple[int, int] | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    clip_timeout_s: float | None = DEFAULT_CLIP_TIMEOUT_S,
) -> BatchResult:
    """Run every input (or, with ``shard = (I, N)``, the I-th of N shards of them); ``on_result``
    is called as each clip finishes. Writes OUT/summary.json (OUT/summary-shard-I-of-N.json).

    Every input that is not wholly in the cache runs in a child process of its own
    (:mod:`.isolation`), ``jobs`` at a time, so a reader or stage that dies in native code, or a
    clip that runs past ``clip_timeout_s``, fails that input alone."""
    started = time.perf_counter()
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    inputs, labels = shard_inputs(inputs, shard)
    # Inputs whose every stage is in the cache are written out here, without starting a child
    # for them (a rerun of a finished batch starts none); the others go to the children.
    done: dict[str, list[ClipResult]] = {}
    for path, label in zip(inputs, labels):
        cached = run_input_if_cached(path, settings, cache, out_root, label)
        if cached is not None:
            done[label] = cached
            for result in cached:
                on_result(result)
    pending = [(path, label) for path, label in zip(inputs, labels) if label not in done]
    if pending and executor == "dask":
        cache_root = str(cache.root) if cache.root is not None else None
        arguments = [
            (str(path), label, [str(p) for p in config_files], list(overrides), cache_root, str(out_root), debug, clip_timeout_s)
            for path, label in pending
        ]
        done.update(_run_dask(arguments, pending, jobs, scheduler, on_result))
    elif pending:
        prepare_stages(settings)  # before the children fork: they inherit what it loads
        done.update(_run_local(pending, settings, cache, out_root, jobs, debug, clip_timeout_s, on_result))
    clips = [r for label in labels for r in done.get(label, [])]
    stages = [get_stage(name)() for name in settings.pipeline.stages]
    batch = BatchResult(clips=clips, inputs=len(inputs), seconds=time.perf_counter() - started, stages=stages)
    summary = batch.summary()
    atomic_write_bytes(out_root / summary_name(shard), readable_json(summary).encode("utf-8"), durable=False)
    atomic_write_bytes(out_root / index_name(shard), index_page(summary, columns_of(stages)).encode("utf-8"), durable=False)
    return batch
