"""How fast a motion goes onto the user's character (``skeleton = "target"``), physics excluded.

For the CMU 02_01 walk and each of four characters of the corpus (the Kenney character, CesiumMan,
RiggedFigure, the HumanIK skeleton): the time to put the mapped rig motion on the character
(:func:`mocap.stages.map.onto_character`: directions, root, planted feet, leg IK), and with the
map stage before it (what ``mocap retarget`` computes between reading and writing), each the best
of a few runs after one that loads the compiled kernels, and their real-time factors (clip
seconds per second of work; the goal is 300 or more). The character is read and mapped once, as
a batch does; that time is printed too.

The last line is ``retarget_realtime_median=<x> retarget_realtime_worst=<x>`` over the characters.

Usage: python benchmarks/retarget_speed.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from mocap.pipeline import StageContext
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.memory import keep_freed_memory
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage, load_character, onto_character

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
WALK = DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh"
CHARACTERS = [DATA / "fbx" / "maya_kenney_character_7700_binary.fbx", DATA / "gltf" / "CesiumMan.glb", DATA / "gltf" / "RiggedFigure.glb",
              DATA / "fbx" / "maya_human_ik_6100_ascii.fbx"]


def best_of(repeats: int, work) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - started)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="runs per figure; the best counts (default 15)")
    args = parser.parse_args()
    keep_freed_memory()  # as the command line does (mocap.pipeline.memory)
    clip = reader_for(WALK)(WALK, ReadOptions(), lambda _: None)[0]
    context = StageContext(clip=clip.name, input_path=WALK, warn=lambda _: None)
    stage = MapStage()
    rig = stage.run({"source": clip}, MapConfig(), context)["rig"]
    map_s = best_of(args.repeats, lambda: stage.run({"source": clip}, MapConfig(), context))
    print(f"{WALK.name}: {rig.num_frames} frames, {rig.duration_s:.2f} s; map {map_s * 1000:.1f} ms ({rig.duration_s / map_s:.0f}x real time)")
    factors = []
    for path in CHARACTERS:
        started = time.perf_counter()
        character = load_character(path)
        load_s = time.perf_counter() - started
        onto_character(rig, character)  # loads the compiled kernels
        onto_s = best_of(args.repeats, lambda c=character: onto_character(rig, c))
        factor = rig.duration_s / onto_s
        factors.append(factor)
        print(f"{path.name:44s} {character.bind.skeleton.num_joints:3d} joints  read+map once {load_s * 1000:6.1f} ms  "
              f"onto {onto_s * 1000:6.2f} ms ({factor:6.0f}x real time)  map+onto {(map_s + onto_s) * 1000:6.1f} ms "
              f"({rig.duration_s / (map_s + onto_s):5.0f}x)")
    print(f"retarget_realtime_median={statistics.median(factors):.0f} retarget_realtime_worst={min(factors):.0f}")


if __name__ == "__main__":
    main()
