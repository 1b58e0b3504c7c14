"""A cached rerun against the first run: `mocap run` of ../shared/data/bvh twice, then once with
only an export option changed. Prints wall times (whole command, interpreter start included) and the
pipeline's own time from summary.json, with ratios to the first run.

Usage: python benchmarks/cache_rerun.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"


def run(out: Path, cache: Path, *extra: str) -> tuple[float, float, dict]:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mocap.pipeline.cli", "run", str(DATA), "-o", str(out), "--cache-dir", str(cache), *extra],
                   check=True, capture_output=True)
    wall = time.perf_counter() - start
    summary = json.loads((out / "summary.json").read_text())
    return wall, summary["seconds"], summary["stage_runs"]


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "out", Path(tmp) / "cache"
        first = run(out, cache)
        second = run(out, cache)
        export_only = run(out, cache, "--set", 'stages.export.units="m"')
    print(f"{'run':28s} {'wall s':>8s} {'pipeline s':>11s} {'wall ratio':>11s} {'pipeline ratio':>15s}  stage runs")
    for name, (wall, pipe, runs) in (("first (cold cache)", first), ("second (all cached)", second), ("export option changed", export_only)):
        print(f"{name:28s} {wall:8.3f} {pipe:11.3f} {wall / first[0]:11.3f} {pipe / first[1]:15.3f}  {runs}")
    print(f"rerun_ratio={second[1] / first[1]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
