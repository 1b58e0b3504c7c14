"""Author ``walk.bvh``: the reference walk on the 18-bone rig (regenerate with ``python make_walk.py``).

A steady walk forward along +Z, built the way an animator keys one: the feet are placed on the
ground first (flat and still for the whole stance, so a planted foot never slides), the pelvis travels at constant speed with a vertical bob, a sideways
sway toward the stance foot and a little yaw and roll; the legs are solved from pelvis and feet
with two-bone IK (knees forward); the spine counter-twists, the head stays level, and the arms hang
and swing against the legs with the elbows bending more on the forward swing.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np

from mocap.converters.bvh import write_bvh
from mocap.pipeline import rotations as rot
from mocap.pipeline.motion import Motion, SourceInfo
from mocap.pipeline.rig import load_rig

FPS = 50
DURATION_S = 8.0
CYCLE_S = 1.1  # one left step and one right step
STRIDE_M = 1.2  # distance a foot travels per cycle
STANCE = 0.62  # fraction of the cycle a foot is on the ground
SWING_PITCH = math.radians(20.0)  # toes down early in the swing, up before the foot lands
CLEARANCE_M = 0.09  # ankle lift in mid swing
FOOT_X_M = 0.088  # ankles under the hip joints: a one-axis ankle then keeps the foot flat
ANKLE_HEIGHT_M = 0.075  # ankle above the ground with the foot flat
MAX_REACH = 0.985  # the knee never locks straight


def smooth(u: np.ndarray) -> np.ndarray:
    """Quintic ease 0 -> 1 with zero velocity and acceleration at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(np.shape(angle) + (3, 3))
    m[..., 0, 0] = 1.0
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 1], m[..., 2, 2] = c, -s, s, c
    return m


def rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(np.shape(angle) + (3, 3))
    m[..., 1, 1] = 1.0
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    return m


def rot_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(np.shape(angle) + (3, 3))
    m[..., 2, 2] = 1.0
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    return m


def foot_track(t: np.ndarray, offset: float, side: float) -> tuple[np.ndarray, np.ndarray]:
    """World ankle positions ``(F, 3)`` and foot pitch ``(F,)`` (positive = toes down) of one foot.

    ``offset`` shifts the foot's cycle (0 for the left foot, 0.5 for the right). The foot is flat and
    still for the whole stance; footprints are ``STRIDE_M`` apart and the pelvis passes over each at
    mid-stance. In swing the ankle rises first (so the sole leaves the ground before it moves on),
    travels with a quintic ease, and the foot points its toes down early and up late in the swing.
    """
    speed = STRIDE_M / CYCLE_S
    phase_time = t / CYCLE_S + offset
    cycle = np.floor(phase_time)
    phase = phase_time - cycle
    plant_z = speed * (cycle + STANCE / 2.0 - offset) * CYCLE_S
    flat = np.stack((np.full(t.shape, side * FOOT_X_M), np.full(t.shape, ANKLE_HEIGHT_M), plant_z), axis=-1)
    swing = phase >= STANCE
    u = np.clip((phase - STANCE) / (1.0 - STANCE), 0.0, 1.0)
    s = smooth(u)
    ankle = flat.copy()
    ankle[:, 2] += STRIDE_M * np.where(swing, s, 0.0)
    ankle[:, 1] += np.where(swing, CLEARANCE_M * np.sin(math.pi * u), 0.0)
    pitch = np.where(swing, SWING_PITCH * np.sin(math.pi * u) ** 2 * (1.0 - 2.0 * u), 0.0)
    return ankle, pitch


def two_bone(hip: np.ndarray, ankle: np.ndarray, forward: np.ndarray, l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """World rotation matrices of thigh and shank ``(F, 3, 3)``: the bones run along their local -Y,
    the knee hinge is their local X, and the knee points toward ``forward``."""
    d = ankle - hip
    dist = np.linalg.norm(d, axis=-1)
    if np.any(dist > MAX_REACH * (l1 + l2)):
        raise ValueError(f"leg over-stretched: {dist.max():.4f} m of {l1 + l2:.4f} m")
    u = d / dist[:, None]
    w = forward - np.sum(forward * u, axis=-1, keepdims=True) * u
    w /= np.linalg.norm(w, axis=-1, keepdims=True)
    cos_a = (l1 * l1 + dist * dist - l2 * l2) / (2.0 * l1 * dist)
    alpha = np.arccos(np.clip(cos_a, -1.0, 1.0))
    knee = hip + l1 * (np.cos(alpha)[:, None] * u + np.sin(alpha)[:, None] * w)
    thigh_dir = (knee - hip) / l1
    shank_dir = (ankle - knee) / np.linalg.norm(ankle - knee, axis=-1, keepdims=True)

    def frame(down: np.ndarray, toward: np.ndarray) -> np.ndarray:
        ey = -down
        ez = toward - np.sum(toward * ey, axis=-1, keepdims=True) * ey
        ez /= np.linalg.norm(ez, axis=-1, keepdims=True)
        ex = np.cross(ey, ez)
        return np.stack((ex, ey, ez), axis=-1)

    thigh = frame(thigh_dir, w)
    hinge = thigh[..., :, 0]
    ey = -shank_dir
    ez = np.cross(hinge, ey)
    shank = np.stack((hinge, ey, ez), axis=-1)
    return thigh, shank


def author() -> Motion:
    rig = load_rig("paper18")
    skeleton = rig.skeleton()
    names = skeleton.names
    index = {n: i for i, n in enumerate(names)}
    frames = int(round(DURATION_S * FPS)) + 1
    t = np.arange(frames) / FPS
    speed = STRIDE_M / CYCLE_S
    w = 2.0 * math.pi * t / CYCLE_S  # left foot strikes at w = 0

    left_ankle, left_pitch = foot_track(t, 0.0, +1.0)
    right_ankle, right_pitch = foot_track(t, 0.5, -1.0)
    # Pelvis: highest at mid-stance (twice a cycle), swaying over the stance foot.
    mid = 2.0 * math.pi * STANCE / 2.0
    # The pelvis rides as high as the legs allow (found below), with a bob of 1.8 cm.
    drop = 0.0
    while True:
        try:
            return _pose(rig, skeleton, index, t, w, mid, speed, left_ankle, left_pitch, right_ankle, right_pitch, drop)
        except ValueError:
            drop += 0.005
            if drop > 0.3:
                raise


def _pose(rig, skeleton, index, t, w, mid, speed, left_ankle, left_pitch, right_ankle, right_pitch, drop):  # type: ignore[no-untyped-def]
    names = skeleton.names
    frames = t.shape[0]
    hip_height = skeleton.offsets_m[0, 1] - drop
    pelvis = np.zeros((frames, 3))
    pelvis[:, 0] = 0.01 * np.cos(w - mid)  # toward the left foot at its mid-stance
    pelvis[:, 1] = hip_height + 0.018 * np.cos(2.0 * (w - mid))
    pelvis[:, 2] = speed * t
    yaw = math.radians(5.0) * np.cos(w - mid + math.pi / 2.0)  # pelvis turns with the swinging leg
    roll = math.radians(1.5) * np.cos(w - mid)
    pelvis_rot = rot_y(yaw) @ rot_z(roll) @ rot_x(np.full(frames, math.radians(4.0)))

    world = np.zeros((frames, len(names), 3, 3))
    world[:] = np.eye(3)
    world[:, index["hip"]] = pelvis_rot
    spine_twist = rot_y(-0.6 * yaw) @ rot_z(-0.5 * roll) @ rot_x(np.full(frames, math.radians(-2.0)))
    world[:, index["hip_to_torso"]] = pelvis_rot @ spine_twist
    world[:, index["torso"]] = rot_y(-0.35 * yaw) @ rot_x(np.full(frames, math.radians(1.0)))
    world[:, index["neck"]] = np.eye(3)  # head level, facing forward

    forward = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (frames, 3))
    l1 = rig.bone("left_upper_leg").length_m
    l2 = rig.bone("left_lower_leg").length_m
    for side, ankle, pitch in (("left", left_ankle, left_pitch), ("right", right_ankle, right_pitch)):
        hip_joint = pelvis + np.einsum("fij,j->fi", pelvis_rot, skeleton.offsets_m[index[f"{side}_upper_leg"]])
        thigh, shank = two_bone(hip_joint, ankle, forward, l1, l2)
        world[:, index[f"{side}_upper_leg"]] = thigh
        world[:, index[f"{side}_lower_leg"]] = shank
        world[:, index[f"{side}_foot"]] = rot_x(pitch)

    # Arms: hanging, swinging against the same side's leg, elbows bending more going forward.
    for side, sign, phase in (("left", 1.0, math.pi), ("right", -1.0, 0.0)):
        swing = math.radians(18.0) * np.cos(w - mid - phase + math.pi / 2.0)
        hang = rot_z(np.full(frames, -sign * math.radians(82.0)))
        world[:, index[f"{side}_shoulder"]] = world[:, index["torso"]]
        upper = rot_x(-swing) @ hang
        world[:, index[f"{side}_upper_arm"]] = world[:, index["torso"]] @ upper
        elbow = math.radians(20.0) + math.radians(12.0) * np.clip(swing / math.radians(18.0), -1.0, 1.0)
        world[:, index[f"{side}_lower_arm"]] = world[:, index[f"{side}_upper_arm"]] @ rot_y(np.full(frames, -sign) * elbow)
        world[:, index[f"{side}_hand"]] = world[:, index[f"{side}_lower_arm"]]

    world_q = rot.from_matrix(world)
    local = np.empty_like(world_q)
    for j, p in enumerate(skeleton.parents):
        local[:, j] = world_q[:, j] if p < 0 else rot.multiply(rot.conjugate(world_q[:, p]), world_q[:, j])
    # Keep the sign continuous from frame to frame (q and -q are the same rotation).
    flips = np.sum(local[1:] * local[:-1], axis=-1) < 0
    sign = np.concatenate((np.ones((1, len(names))), np.cumprod(np.where(flips, -1.0, 1.0), axis=0)))
    local *= sign[..., None]
    return Motion(
        name="walk",
        skeleton=skeleton,
        frame_time_s=Fraction(1, FPS),
        root_translation_m=pelvis,
        local_rotations_quat_wxyz=local,
        source=SourceInfo(path="", format="", units="m", meters_per_unit=1.0, up_axis="y"),
    )


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("walk.bvh")
    write_bvh(author(), out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
