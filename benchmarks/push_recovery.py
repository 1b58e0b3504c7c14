"""The push-recovery curve of the authored walk: how often the body stays up, per impulse and direction.

Torso pushes of 0.2 s at seven moments of the demo walk (1.5 to 3 s, every 0.25 s) from the front,
back, left and right, at 20, 40, 60, 80, 100 and 120 N s, with the default settings, with
``fall_style = "ragdoll"``, with ``root_assist = 0`` and without the stance legs' support
(``leg_support = leg_balance = leg_feed_forward = stance_ik = 0``). Prints, per setting, the survival rate
per impulse and direction (runs without a reported fall, of seven), and for the falls how many
went the way they were pushed. The last line of each setting is
``<setting> survived_20=<n>/28 survived_40=<n>/28 fell_pushed_way_120=<n>/28``.

Usage: python benchmarks/push_recovery.py [-j N] [--impulses 20,40,...] [--settings default,ragdoll,no_assist,no_leg_support]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
WALK = REPO / "configs" / "motions" / "walk.bvh"
MOMENTS = (1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0)
#: The push's direction in the character's frame (+X its left, +Z its forward) and the way a
#: body pushed so falls: a push from behind (toward +Z) falls it to the front.
DIRECTIONS = {"from behind": ((0.0, 0.0, 1.0), "front"), "from the front": ((0.0, 0.0, -1.0), "back"),
              "from the right": ((1.0, 0.0, 0.0), "left"), "from the left": ((-1.0, 0.0, 0.0), "right")}
SETTINGS: dict[str, dict[str, Any]] = {"default": {}, "ragdoll": {"fall_style": "ragdoll"}, "no_assist": {"root_assist": 0.0},
                                      "no_leg_support": {"leg_support": 0.0, "leg_balance": 0.0, "leg_feed_forward": 0.0, "stance_ik": 0.0}}


def _run(job: tuple[str, float, str, float]) -> tuple[str, float, str, float, str | None]:
    from mocap.converters.bvh import read_bvh
    from mocap.pipeline import StageContext
    from mocap.pipeline.schema import build_config
    from mocap.stages.track import TrackConfig, TrackStage

    setting, impulse, direction, moment = job
    (walk,) = read_bvh(WALK)
    unit, _ = DIRECTIONS[direction]
    magnitude = impulse / 0.2
    push = {"time": moment, "body": "torso", "force": [magnitude * c for c in unit], "duration": 0.2}
    config = build_config(TrackConfig, {**SETTINGS[setting], "perturbations": [push]}, "stages.track")
    try:
        report = TrackStage().run({"source": walk}, config, StageContext(clip="walk", input_path=WALK, warn=lambda _: None))["tracking"].data
    except Exception as exc:  # a failed run counts as a fall, with its reason
        return setting, impulse, direction, moment, f"failed: {exc}"
    fall = report["fall"]
    return setting, impulse, direction, moment, None if fall is None else str(fall["direction"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-j", "--jobs", type=int, default=2)
    parser.add_argument("--impulses", default="20,40,60,80,100,120")
    parser.add_argument("--settings", default=",".join(SETTINGS))
    args = parser.parse_args()
    impulses = [float(v) for v in args.impulses.split(",")]
    settings = args.settings.split(",")
    jobs = [(s, i, d, m) for s in settings for i in impulses for d in DIRECTIONS for m in MOMENTS]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(_run, jobs))
    for setting in settings:
        print(f"{setting}: survived of {len(MOMENTS)} per direction (falls the pushed way)")
        print(f"  {'N s':>5s}  " + "  ".join(f"{d:>16s}" for d in DIRECTIONS) + "     total")
        totals: dict[float, tuple[int, int]] = {}
        for impulse in impulses:
            cells = []
            survived_all = pushed_all = 0
            for direction, (_, falls_way) in DIRECTIONS.items():
                outcomes = [r[4] for r in results if r[0] == setting and r[1] == impulse and r[2] == direction]
                survived = sum(o is None for o in outcomes)
                pushed = sum(o == falls_way for o in outcomes)
                survived_all += survived
                pushed_all += pushed
                cells.append(f"{survived}/{len(outcomes)} ({pushed} {falls_way})".rjust(16))
            totals[impulse] = (survived_all, pushed_all)
            print(f"  {impulse:5.0f}  " + "  ".join(cells) + f"  {survived_all:3d}/{len(MOMENTS) * len(DIRECTIONS)}")
        count = len(MOMENTS) * len(DIRECTIONS)
        line = f"{setting}"
        for impulse, key in ((20.0, "survived_20"), (40.0, "survived_40")):
            if impulse in totals:
                line += f" {key}={totals[impulse][0]}/{count}"
        if 120.0 in totals:
            line += f" fell_pushed_way_120={totals[120.0][1]}/{count}"
        print(line)


if __name__ == "__main__":
    main()
