"""Batch throughput: a folder of 42 clips (the corpus BVH files repeated under other names) through
the default pipeline with -j 1 and -j 2, then again with every stage in the cache, in one run.

Prints each run's wall time and, as its last line, ``speedup_j2=<x> rerun_speedup=<y>
cached_speedup=<z> cached_speedup_j2=<w>`` (goals: at least 1.7 and at least 20). Each
configuration gets its own fresh cache folder so the first runs compute everything. Then:

- the rerun repeats the first -j 2 command as it was (same output folder): every stage comes from
  the cache and outputs that are already current are left alone; ``rerun_speedup`` is against
  that first -j 2 run;
- the cached run repeats it into a fresh output folder, so every output file is written again;
  ``cached_speedup`` is against the first -j 1 run, ``cached_speedup_j2`` against the first -j 2.

Each cached run is the best of three. A cached run's time is mostly the interpreter's start and imports (about 0.25 s) and, into a fresh
folder, writing the outputs.

Usage: python benchmarks/batch_scaling.py [--clips N]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
SOURCES = ["cmu_cgspeed_02_01_walk.bvh", "cmu_cgspeed_09_03_run.bvh", "bvhtoolbox_walk01.bvh", "cmu_3dsmax_131_01_walk.bvh", "mocapbank_sit_stand.bvh", "cmu_cgspeed_01_01_jump.bvh"]


def run(folder: Path, out: Path, cache: Path, jobs: int) -> tuple[float, dict]:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "mocap.pipeline.cli", "run", str(folder), "-o", str(out), "--cache-dir", str(cache), "-j", str(jobs)], capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"mocap run -j {jobs} failed: {done.stderr.strip().splitlines()[-1:]}")
    return seconds, json.loads((out / "summary.json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=42)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="mocap-batch-") as tmp:
        root = Path(tmp)
        folder = root / "takes"
        folder.mkdir()
        for i in range(args.clips):
            shutil.copyfile(DATA / SOURCES[i % len(SOURCES)], folder / f"take{i:03d}.bvh")
        one, _ = run(folder, root / "out1", root / "cache1", 1)
        two, _ = run(folder, root / "out2", root / "cache2", 2)
        # The cached runs take well under a second, where the machine's noise is a large part:
        # each is timed three times and the best kept (the first runs are timed once).
        rerun = min(run(folder, root / "out2", root / "cache2", 2)[0] for _ in range(3))
        cached_runs = []
        for k in range(3):
            seconds, summary = run(folder, root / f"out3_{k}", root / "cache2", 2)
            cached_runs.append(seconds)
        cached = min(cached_runs)
    print(f"{args.clips} clips, default pipeline (import, map, track, export)")
    print(f"  -j 1            {one:8.2f} s")
    print(f"  -j 2            {two:8.2f} s")
    print(f"  -j 2, rerun     {rerun:8.2f} s   (the same command again)")
    print(f"  -j 2, cached    {cached:8.2f} s   ({summary['stage_runs']['cached']} of {summary['stage_runs']['cached'] + summary['stage_runs']['computed']} stage runs from the cache)")
    print(f"speedup_j2={one / two:.2f} rerun_speedup={two / rerun:.1f} cached_speedup={one / cached:.1f} cached_speedup_j2={two / cached:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
