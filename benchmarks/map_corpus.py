"""The map stage on every humanoid clip of the corpus: how faithful, how clamped, how fast.

For each clip of ../shared/data that maps (and the ones that are refused, with the reason): the
preset, the bone direction error (mean, 95th percentile; mocap's own measure of the source against
the rig motion), the rig bones clamped on more than 5 % of the frames, the stance sliding of the
source's and the rig's ankles, how high the rig's planted soles are above the floor (the median
over both feet's planted frames, and the 90th percentile; report.json has them per foot), the map stage's time (the best of ten runs, after one that loads
the compiled kernels) and its real-time factor, and the import time beside it. With ``--track``,
the track stage's time on the mapped clip too (the best of three runs), and map's share of it.
The process keeps freed memory for reuse as the command line does (:mod:`mocap.pipeline.memory`).

Ends with the distribution over the clips that mapped: how many, the median and the worst of the
direction error, and the median real-time factor; the last line is
``mapped=<n>/<m> direction_mean_median=<deg> direction_p95_worst=<deg> map_realtime_median=<x>``.

Usage: python benchmarks/map_corpus.py [--track] [--only SUBSTRING]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from mocap.pipeline import StageContext
from mocap.pipeline.errors import MocapError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.memory import keep_freed_memory
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
READABLE = (".bvh", ".fbx", ".glb", ".gltf")
REPEATS = 10  # map runs per clip; the best counts (the machine is shared)
TRACK_REPEATS = 3  # track runs per clip with --track, likewise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--track", action="store_true", help="also time the track stage on each mapped clip")
    parser.add_argument("--only", default="", help="only files whose name contains this")
    args = parser.parse_args()
    keep_freed_memory()  # as the command line does (mocap.pipeline.memory)
    stage = MapStage()
    rows = []
    for path in sorted(p for p in DATA.rglob("*") if p.suffix.lower() in READABLE and args.only in p.name):
        started = time.perf_counter()
        try:
            clips = reader_for(path)(path, ReadOptions(), lambda _: None)
        except MocapError as exc:
            print(f"{path.name:48s} unreadable: {exc}")
            continue
        read_s = time.perf_counter() - started
        for clip in clips:
            context = StageContext(clip=clip.name, input_path=path, warn=lambda _: None)
            try:
                out = stage.run({"source": clip}, MapConfig(), context)  # also loads the compiled kernels, once
            except MocapError as exc:
                print(f"{clip.name[:48]:48s} refused: {' '.join(str(exc).split())[:110]}")
                continue
            map_s = float("inf")
            for _ in range(REPEATS):  # the best of a few: the machine is shared
                started = time.perf_counter()
                stage.run({"source": clip}, MapConfig(), context)
                map_s = min(map_s, time.perf_counter() - started)
            report = out["mapping"].data
            errors = report["direction_error_deg"]
            clamped = {b: n for b, n in report["clamped_frames"].items() if n > 0.05 * out["rig"].num_frames}
            sliding = report["stance_sliding"]
            slide = " ".join(f"{s[0]} {v['source_cm_s']:.1f}/{v['rig_cm_s']:.1f}" for s, v in sliding.items())
            soles = [v["sole_height_mm"] for v in sliding.values() if v["sole_height_mm"] is not None]
            sole_median = statistics.median(v["median"] for v in soles) if soles else float("nan")
            sole_p90 = max(v["p90"] for v in soles) if soles else float("nan")
            realtime = clip.duration_s / map_s if map_s > 0 else float("inf")
            row = {"clip": clip.name, "mean": errors["mean"], "p95": errors["p95"], "realtime": realtime, "sole": sole_median}
            line = (f"{clip.name[:48]:48s} {report['preset'][:14]:14s} dir {errors['mean']:5.2f}/{errors['p95']:5.2f} deg  "
                    f"slide(src/rig cm/s) {slide:22s} planted sole {sole_median:5.1f}/{sole_p90:5.1f} mm  map {map_s * 1000:7.1f} ms ({realtime:6.1f}x rt) import {read_s * 1000:6.1f} ms"
                    f"  clamped>5%: {','.join(f'{b}:{n}' for b, n in clamped.items()) or '-'}")
            if args.track:
                from mocap.stages.track import TrackConfig, TrackStage

                track_s = float("inf")
                for _ in range(TRACK_REPEATS):
                    started = time.perf_counter()
                    TrackStage().run({"rig": out["rig"]}, TrackConfig(), context)
                    track_s = min(track_s, time.perf_counter() - started)
                line += f"  track {track_s:6.2f} s (map/track {map_s / track_s:.3f})"
                row["ratio"] = map_s / track_s
            print(line, flush=True)
            rows.append(row)
    if rows:
        means = [r["mean"] for r in rows]
        worst = max(rows, key=lambda r: r["p95"])
        print(f"{len(rows)} clips mapped: direction error mean median {statistics.median(means):.2f} deg, worst mean {max(means):.2f}; "
              f"p95 worst {worst['p95']:.2f} ({worst['clip']}); real-time factor median {statistics.median(r['realtime'] for r in rows):.1f}")
        if args.track:
            print(f"map/track time ratio: median {statistics.median(r['ratio'] for r in rows):.3f}, worst {max(r['ratio'] for r in rows):.3f}")
        soles = [r["sole"] for r in rows if r["sole"] == r["sole"]]
        if soles:
            print(f"planted sole height: median over the clips {statistics.median(soles):.1f} mm, worst {max(soles):.1f} mm")
        print(f"mapped={len(rows)} direction_mean_median={statistics.median(means):.3f} direction_p95_worst={worst['p95']:.3f} "
              f"map_realtime_median={statistics.median(r['realtime'] for r in rows):.1f}")


if __name__ == "__main__":
    main()
