"""Preview speed: the ``preview`` stage on a 10-second clip at 640x360, every 4th frame (goal: at
most 30 s on the project's 2-core machine), beside a bare ``mujoco.Renderer`` loop drawing the same
frames of the plain model (no captions, no files), in one run.

The clip is the CMU hop 131_03 (10.4 s at 120 fps, 1248 frames: 312 rendered), mapped and tracked
first with the default settings. Prints both times and, as its last line,
``preview_s=<x> bare_render_s=<y> ratio=<x/y>``.

Usage: python benchmarks/preview_speed.py
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # for the bare loop's mujoco.Renderer; before mujoco is imported

import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLIP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh" / "cmu_3dsmax_scaled_131_03_hop_meters.bvh"


def main() -> int:
    import mujoco

    from mocap.pipeline.artifacts import decode_artifacts
    from mocap.pipeline.bundle import read_bundle
    from mocap.pipeline.rig import load_rig
    from mocap.pipeline.stage import StageContext
    from mocap.stages.preview import PreviewConfig, PreviewStage
    from mocap.stages.preview.scene import motion_qpos
    from mocap.stages.track.body import build_character

    with tempfile.TemporaryDirectory(prefix="mocap-preview-bench-") as tmp:
        root = Path(tmp)
        cli = [sys.executable, "-m", "mocap.pipeline.cli", "stage"]
        steps = [("import", CLIP, root / "a.mcb"), ("map", root / "a.mcb", root / "b.mcb"), ("track", root / "b.mcb", root / "c.mcb")]
        for name, source, target in steps:
            subprocess.run([*cli, name, str(source), "-o", str(target)], check=True, capture_output=True)
        artifacts = decode_artifacts(read_bundle(root / "c.mcb"))
        motion = artifacts["simulated"]
        config = PreviewConfig()
        rows = range(0, motion.num_frames, config.step)
        print(f"{CLIP.name}: {motion.num_frames} frames, {motion.num_frames * float(motion.frame_time_s):.1f} s; "
              f"{len(rows)} frames rendered at {config.width}x{config.height}")

        inputs = {name: artifacts[name] for name in PreviewStage().inputs_for(config, artifacts)}
        started = time.perf_counter()
        files = PreviewStage().run(inputs, config, StageContext(clip="hop", input_path=CLIP, warn=lambda line: None))["files"]
        preview_s = time.perf_counter() - started
        print(f"  preview stage   {preview_s:7.2f} s   ({len(files.files)} files, {sum(map(len, files.files.values())) / 1e6:.1f} MB)")

        character = build_character(load_rig("paper18"), timestep_s=0.005)
        qpos = motion_qpos(character, motion)
        data = mujoco.MjData(character.model)
        character.model.vis.global_.offwidth, character.model.vis.global_.offheight = config.width, config.height
        started = time.perf_counter()
        with mujoco.Renderer(character.model, config.height, config.width) as renderer:
            for row in rows:
                data.qpos[:] = qpos[row]
                mujoco.mj_kinematics(character.model, data)
                renderer.update_scene(data)
                renderer.render()
        bare_s = time.perf_counter() - started
        print(f"  bare Renderer   {bare_s:7.2f} s   (the plain model at MuJoCo's default quality: 4096 shadow map, 4x multisampling; no floor texture, ghost or files)")
    print(f"preview_s={preview_s:.2f} bare_render_s={bare_s:.2f} ratio={preview_s / bare_s:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
