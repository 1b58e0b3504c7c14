"""The track stage's speed against a bare ``mj_step`` loop over the same compiled model and steps.

For each clip: the track stage's run with its default configuration (``TrackStage().run``: the
character and reference built, the control loop with the levels, the root assist, the legs'
support, the balance monitor and the contact bookkeeping, and the report) and a bare loop that
replays the same ``mj_step(model, data, nstep=k)`` calls on the same model, restoring before
each the state, the inputs and the model's changed fields the stage had there (only the
``mj_step`` calls are timed), in one run. Prints both, the control loop's own
share, the real-time factor (simulated seconds per wall second of the stage) and the overhead
ratio (stage / bare loop); the last line is ``realtime_factor=<x> overhead_vs_mj_step=<y>`` for
the demo walk. The real CMU walk (../shared/data/bvh/cmu_cgspeed_02_01_walk.bvh) is mapped onto
the rig by the map stage first.

Usage: python benchmarks/track_speed.py [--rounds N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import mocap.stages.track.simulate as loop
from mocap.converters.bvh import read_bvh
from mocap.pipeline import Motion, StageContext
from mocap.stages.map import MapConfig, MapStage
from mocap.stages.track import TrackConfig, TrackStage

REPO = Path(__file__).resolve().parents[1]
WALK = REPO / "configs" / "motions" / "walk.bvh"
CMU_WALK = REPO.parent / "shared" / "data" / "bvh" / "cmu_cgspeed_02_01_walk.bvh"


def on_rig(path: Path) -> Motion:
    motion = read_bvh(path)[0]
    if path == WALK:
        return motion
    context = StageContext(clip=path.stem, input_path=path, warn=lambda _: None)
    return MapStage().run({"source": motion}, MapConfig(), context)["rig"]


def run_stage(motion: Motion, steps: list[tuple[Any, ...]] | None = None) -> tuple[float, float]:
    """One run of the track stage: its wall time and its control loop's (s). With ``steps``, the
    model and the state and inputs of every ``mj_step`` call are appended to it (untimed use)."""
    simulate, step = loop.simulate, mujoco.mj_step
    looped = [0.0]
    recorded: list[tuple[Any, ...]] = steps if steps is not None else []

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return simulate(*args, **kwargs)
        finally:
            looped[0] += time.perf_counter() - started

    def recording(model: Any, data: Any, nstep: int = 1) -> None:
        fields = [getattr(model, name).copy() for name in loop._CHANGED_FIELDS]
        if recorded and all(np.array_equal(a, b) for a, b in zip(fields, recorded[-1][-1])):
            fields = recorded[-1][-1]  # unchanged since the last call: the same arrays, not restored again
        recorded.append((model, nstep, data.qpos.copy(), data.qvel.copy(), data.act.copy(), data.ctrl.copy(),
                         data.qfrc_applied.copy(), data.xfrc_applied.copy(), fields))
        step(model, data, nstep=nstep)

    loop.simulate = timed  # type: ignore[assignment]
    if steps is not None:
        mujoco.mj_step = recording
    try:
        context = StageContext(clip="speed", input_path=WALK, warn=lambda _: None)
        started = time.perf_counter()
        TrackStage().run({"rig": motion}, TrackConfig(), context)
        return time.perf_counter() - started, looped[0]
    finally:
        loop.simulate, mujoco.mj_step = simulate, step  # type: ignore[assignment]


def measure(path: Path, rounds: int) -> tuple[float, float, float, float]:
    """Simulated seconds, and the best stage, control-loop and bare-loop times (s)."""
    motion = on_rig(path)
    steps: list[tuple[Any, ...]] = []
    run_stage(motion, steps)
    model = steps[0][0]
    duration = len(steps) * steps[0][1] * model.opt.timestep
    stage_best = loop_best = bare_best = float("inf")
    for _ in range(rounds):
        stage, looped = run_stage(motion)
        stage_best, loop_best = min(stage_best, stage), min(loop_best, looped)
        # The bare loop replays the stage's own trajectory on the model as the stage had it at
        # each call (the feet's grip, the servos' gains, the assist's caps change as it goes):
        # MuJoCo does exactly the same work; only the control logic around mj_step is missing.
        # Only the mj_step calls are timed, not the restoring.
        saved = [getattr(model, name).copy() for name in loop._CHANGED_FIELDS]
        data = mujoco.MjData(model)
        bare, fields_now = 0.0, None
        for _, nstep, qpos, qvel, act, ctrl, qfrc, xfrc, fields in steps:
            if fields is not fields_now:
                for name, value in zip(loop._CHANGED_FIELDS, fields):
                    getattr(model, name)[:] = value
                fields_now = fields
            data.qpos[:] = qpos
            data.qvel[:] = qvel
            data.act[:] = act
            data.ctrl[:] = ctrl
            data.qfrc_applied[:] = qfrc
            data.xfrc_applied[:] = xfrc
            start = time.perf_counter()
            mujoco.mj_step(model, data, nstep=nstep)
            bare += time.perf_counter() - start
        for name, value in zip(loop._CHANGED_FIELDS, saved):
            getattr(model, name)[:] = value
        bare_best = min(bare_best, bare)
    return duration, stage_best, loop_best, bare_best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print(f"mujoco {mujoco.__version__}; best of {args.rounds} rounds")
    print(f"{'clip':12s} {'sim s':>7s} {'stage s':>8s} {'loop s':>7s} {'mj_step s':>10s} {'realtime':>9s} {'overhead':>9s}")
    results = {}
    for name, path in (("CMU 02_01", CMU_WALK), ("demo walk", WALK)):
        if not path.is_file():
            print(f"{name:12s} (missing: {path})")
            continue
        duration, stage, looped, bare = results[name] = measure(path, args.rounds)
        print(f"{name:12s} {duration:7.2f} {stage:8.3f} {looped:7.3f} {bare:10.3f} {duration / stage:8.1f}x {stage / bare:8.2f}x")
    duration, stage, _, bare = results["demo walk"]
    print(f"realtime_factor={duration / stage:.1f} overhead_vs_mj_step={stage / bare:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
