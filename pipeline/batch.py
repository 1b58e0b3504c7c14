"""Batches: find the inputs, give each a unique output name, run them on N worker processes.

One bad file never stops a batch: each input's failure is recorded (file, stage, one-line reason)
in its report.json and in OUT/summary.json, and the batch goes on.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bundle import atomic_write_bytes
from .cache import Cache
from .config import Settings, load_settings
from .errors import UsageError
from .registry import readable_extensions
from .runner import ClipResult, results_from_json, run_input

__all__ = ["collect_inputs", "assign_labels", "BatchResult", "run_batch"]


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
    labels = [p.stem for p in paths]
    depth = 1
    while len(set(labels)) < len(labels) and depth < 8:
        counts = {label: labels.count(label) for label in labels}
        labels = [
            "_".join([*p.resolve().parent.parts[-depth:], p.stem]) if counts[label] > 1 else label
            for p, label in zip(paths, labels)
        ]
        depth += 1
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f"{label}-{seen[label]}")
    return out


@dataclass
class BatchResult:
    clips: list[ClipResult]
    inputs: int
    seconds: float

    @property
    def failed(self) -> list[ClipResult]:
        return [c for c in self.clips if c.status != "ok"]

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
            "failures": [{"file": c.input, "clip": c.clip, "stage": c.stage, "reason": c.reason} for c in self.failed],
            "results": [
                {
                    "clip": c.clip,
                    "input": c.input,
                    "status": c.status,
                    "stage": c.stage,
                    "reason": c.reason,
                    "seconds": round(c.seconds, 6),
                    "outputs": [f"{c.clip}/{o}" for o in c.outputs],
                    "cached_stages": [s.name for s in c.stages if s.cached],
                }
                for c in self.clips
            ],
        }


def _worker(
    path: str, label: str, config_files: list[str], overrides: list[str], cache_root: str | None, out_root: str, debug: bool
) -> str:
    """Run one input in a worker process; results go back as JSON text (nothing is pickled back)."""
    settings = load_settings([Path(p) for p in config_files], overrides)
    cache = Cache(Path(cache_root) if cache_root else None)
    results = run_input(Path(path), settings, cache, Path(out_root), label, debug=debug)
    return json.dumps([r.to_json() for r in results])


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
) -> BatchResult:
    """Run every input; ``on_result`` is called as each clip finishes. Writes OUT/summary.json."""
    started = time.perf_counter()
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    labels = assign_labels(inputs)
    clips: list[ClipResult] = []
    if jobs <= 1 or len(inputs) <= 1:
        for path, label in zip(inputs, labels):
            for result in run_input(path, settings, cache, out_root, label, debug=debug):
                clips.append(result)
                on_result(result)
    else:
        cache_root = str(cache.root) if cache.root is not None else None
        order = {label: i for i, label in enumerate(labels)}
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {
                pool.submit(
                    _worker,
                    str(path),
                    label,
                    [str(p) for p in config_files],
                    list(overrides),
                    cache_root,
                    str(out_root),
                    debug,
                ): (path, label)
                for path, label in zip(inputs, labels)
            }
            gathered: list[tuple[int, ClipResult]] = []
            for future in as_completed(futures):
                path, label = futures[future]
                try:
                    results = results_from_json(json.loads(future.result()))
                except Exception as exc:  # a worker that died: that input failed, the batch goes on
                    results = [ClipResult(clip=label, input=str(path), status="failed", stage="worker", reason=f"worker failed: {type(exc).__name__}: {exc}")]
                for result in results:
                    gathered.append((order[label], result))
                    on_result(result)
            clips = [r for _, r in sorted(gathered, key=lambda item: item[0])]
    batch = BatchResult(clips=clips, inputs=len(inputs), seconds=time.perf_counter() - started)
    atomic_write_bytes(out_root / "summary.json", json.dumps(batch.summary(), indent=2).encode("utf-8"), durable=False)
    return batch
