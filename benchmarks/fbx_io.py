"""FBX read and write time on a 10,000-frame, 60-joint clip (goal: at most 1 s each).

The clip is made here: a 60-joint humanoid-sized tree (a seven-bone spine, a head with jaw and eyes, two arms with five-finger
hands, two legs) swinging smoothly, at 120 fps. Timed, best of ``--rounds``, in one run:

- mocap's FBX writer (binary 7.4) and reader (ufbx, every frame evaluated);
- mocap's BVH writer and reader on the same clip, for scale;
- Blender's FBX importer on the same file, when ``bpy`` is installed (a peer, one round: it is slow).

The last line is ``fbx_read_s=<x> fbx_write_s=<y>``.

Usage: python benchmarks/fbx_io.py [--rounds N] [--frames F]
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import numpy as np

from mocap.converters.bvh import read_bvh, write_bvh
from mocap.converters.fbx import read_fbx, write_fbx
from mocap.pipeline import rotations as rot
from mocap.pipeline.motion import Motion, SourceInfo
from mocap.pipeline.skeleton import Skeleton


def sixty_joints() -> Skeleton:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []

    def add(name: str, parent: int, offset: tuple[float, float, float]) -> int:
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        return len(names) - 1

    hips = add("Hips", -1, (0.0, 1.0, 0.0))
    spine = hips
    for i in range(7):
        spine = add(f"Spine{i}", spine, (0.0, 0.07, 0.0))
    head = add("Neck", spine, (0.0, 0.1, 0.0))
    head = add("Head", head, (0.0, 0.12, 0.0))
    add("HeadTop", head, (0.0, 0.12, 0.0))
    add("Jaw", head, (0.0, -0.03, 0.06))
    add("LeftEye", head, (0.03, 0.05, 0.08))
    add("RightEye", head, (-0.03, 0.05, 0.08))
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        joint = add(f"{side}Shoulder", spine, (sign * 0.05, 0.05, 0.0))
        joint = add(f"{side}Arm", joint, (sign * 0.15, 0.0, 0.0))
        joint = add(f"{side}ForeArm", joint, (sign * 0.28, 0.0, 0.0))
        hand = add(f"{side}Hand", joint, (sign * 0.25, 0.0, 0.0))
        for finger in range(5):
            joint = hand
            for k in range(3):
                joint = add(f"{side}Finger{finger}_{k}", joint, (sign * 0.03, 0.0, 0.01 * (finger - 2)))
        leg = add(f"{side}UpLeg", hips, (sign * 0.1, -0.05, 0.0))
        leg = add(f"{side}Leg", leg, (0.0, -0.42, 0.0))
        leg = add(f"{side}Foot", leg, (0.0, -0.4, 0.0))
        add(f"{side}Toe", leg, (0.0, -0.05, 0.12))
    if len(names) != 60:
        raise SystemExit(f"expected 60 joints, got {len(names)}")
    return Skeleton(names=tuple(names), parents=tuple(parents), offsets_m=np.array(offsets))


def swinging(skeleton: Skeleton, frames: int) -> Motion:
    t = np.arange(frames) / 120.0
    joints = skeleton.num_joints
    phase = np.linspace(0.0, 2.0 * np.pi, joints, endpoint=False)
    axis = np.stack([np.sin(phase), np.cos(phase), np.sin(2 * phase) + 0.5], axis=1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = 0.6 * np.sin(2.0 * np.pi * 0.8 * t[:, None] + phase[None, :])
    quats = rot.from_axis_angle(np.broadcast_to(axis, (frames, joints, 3)), angle)
    root = np.stack([0.3 * np.sin(t), 1.0 + 0.02 * np.sin(6 * t), 1.4 * t], axis=1)
    return Motion(
        name="bench",
        skeleton=skeleton,
        frame_time_s=Fraction(1, 120),
        root_translation_m=root,
        local_rotations_quat_wxyz=quats,
        source=SourceInfo(units="cm", meters_per_unit=0.01, up_axis="y"),
    )


def best(rounds: int, fn: Callable[[], object]) -> float:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def blender_import(path: Path) -> float | None:
    if importlib.util.find_spec("bpy") is None:
        return None
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    start = time.perf_counter()
    bpy.ops.import_scene.fbx(filepath=str(path), automatic_bone_orientation=False)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--frames", type=int, default=10_000)
    args = parser.parse_args()
    motion = swinging(sixty_joints(), args.frames)
    with tempfile.TemporaryDirectory() as folder:
        fbx, bvh = Path(folder) / "bench.fbx", Path(folder) / "bench.bvh"
        write_s = best(args.rounds, lambda: write_fbx(motion, fbx))
        read_s = best(args.rounds, lambda: read_fbx(fbx))
        bvh_write_s = best(args.rounds, lambda: write_bvh(motion, bvh))
        bvh_read_s = best(args.rounds, lambda: read_bvh(bvh))
        (back,) = read_fbx(fbx)
        if back.num_frames != motion.num_frames or sorted(back.skeleton.names) != sorted(motion.skeleton.names):
            raise SystemExit("the FBX read back is not the clip written")
        size_mb = fbx.stat().st_size / 1e6
        blender_s = blender_import(fbx)
    print(f"clip: {motion.num_frames} frames, {motion.skeleton.num_joints} joints, 120 fps; FBX file {size_mb:.1f} MB")
    print(f"{'':16s}{'write s':>10s}{'read s':>10s}")
    print(f"{'mocap FBX':16s}{write_s:10.3f}{read_s:10.3f}")
    print(f"{'mocap BVH':16s}{bvh_write_s:10.3f}{bvh_read_s:10.3f}")
    if blender_s is not None:
        print(f"{'Blender FBX':16s}{'':>10s}{blender_s:10.3f}   (import; read ratio mocap/Blender {read_s / blender_s:.3f})")
    print(f"fbx_read_s={read_s:.3f} fbx_write_s={write_s:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
