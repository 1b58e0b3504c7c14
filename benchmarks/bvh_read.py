"""BVH read time on the real files in ../shared/data/bvh: mocap against pybvh and bvhio, side by side.

mocap's time is for the full validated Motion (skeleton, quaternions, units converted to meters);
pybvh's for its Bvh object (Euler angles in radians), bvhio's for ``readAsBvh`` (its lightest reader).
mocap and pybvh are timed in turn within each round on the same file (best of 25 rounds), so machine
noise hits both alike; bvhio, far slower, gets 3 rounds. The last line is ``speedup_vs_pybvh=<x>`` for cmu_cgspeed_01_01_jump.bvh.

Usage: python benchmarks/bvh_read.py [--rounds N]
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Callable
from pathlib import Path

import bvhio
import pybvh

from mocap.converters import bvh

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
TARGET = "cmu_cgspeed_01_01_jump.bvh"


def interleaved(rounds: int, readers: list[Callable[[], object]]) -> list[float | str]:
    """Best time in seconds of each reader, timed in turn within every round (so a noisy moment
    hits all of them), or the error a reader raised on this file."""
    results: list[list[float] | str] = []
    for fn in readers:
        try:
            fn()
            results.append([])
        except Exception as exc:
            results.append(f"fails: {type(exc).__name__}")
    for _ in range(rounds):
        for fn, times in zip(readers, results):
            if isinstance(times, list):
                gc.collect()
                start = time.perf_counter()
                fn()
                times.append(time.perf_counter() - start)
    return [min(t) if isinstance(t, list) else t for t in results]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=25)
    args = parser.parse_args()
    files = sorted(DATA.glob("*.bvh"))
    if not files:
        raise SystemExit(f"no BVH files in {DATA}")
    print(f"mocap scanner: {bvh.SCANNER}; best of {args.rounds} rounds (bvhio: best of 3)")
    print(f"{'file':42s} {'frames':>6s} {'mocap ms':>9s} {'pybvh ms':>9s} {'bvhio ms':>9s} {'vs pybvh':>9s} {'vs bvhio':>9s}")
    target_ratio = None
    for path in files:
        frames = bvh.read_bvh(path)[0].num_frames  # warm the file cache and check it reads
        ours, theirs = interleaved(args.rounds, [lambda p=path: bvh.read_bvh(p), lambda p=path: pybvh.read_bvh_file(p)])
        (other,) = interleaved(3, [lambda p=path: bvhio.readAsBvh(str(p))])
        assert isinstance(ours, float)
        cells = [f"{t * 1e3:9.2f}" if isinstance(t, float) else f"{t[:9]:>9s}" for t in (ours, theirs, other)]
        ratios = [f"{t / ours:8.2f}x" if isinstance(t, float) else f"{'-':>9s}" for t in (theirs, other)]
        print(f"{path.name:42s} {frames:6d} {' '.join(cells)} {' '.join(ratios)}")
        if isinstance(theirs, str):
            print(f"  {'':40s} pybvh {theirs}; bvhio {other if isinstance(other, str) else 'ok'}")
        if path.name == TARGET and isinstance(theirs, float):
            target_ratio = theirs / ours
    if target_ratio is None:
        raise SystemExit(f"{TARGET} not found in {DATA}")
    print(f"speedup_vs_pybvh={target_ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
