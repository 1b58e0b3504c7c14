"""Skeleton and Motion validate on construction and name the joint and frame at fault."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mocap.pipeline import Motion, MotionError, Skeleton, forward_kinematics


def chain() -> Skeleton:
    return Skeleton(names=("root", "mid", "tip"), parents=(-1, 0, 1), offsets_m=[[0, 1, 0], [0, 1, 0], [1, 0, 0]],
                    end_site_parents=(2,), end_site_offsets_m=[[0.5, 0, 0]])


def motion(**changes: object) -> Motion:
    frames = 4
    rot = np.zeros((frames, 3, 4))
    rot[..., 0] = 1.0
    fields: dict[str, object] = dict(name="m", skeleton=chain(), frame_time_s=Fraction(1, 30),
                                     root_translation_m=np.zeros((frames, 3)), local_rotations_quat_wxyz=rot)
    fields.update(changes)
    return Motion(**fields)  # type: ignore[arg-type]


def test_forward_kinematics_by_hand() -> None:
    rot = np.zeros((1, 3, 4))
    rot[..., 0] = 1.0
    # Turn "mid" 90 degrees about Z: the tip's offset (1, 0, 0) then points along +Y.
    rot[0, 1] = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    m = motion(local_rotations_quat_wxyz=rot, root_translation_m=[[0.0, 0.0, 2.0]])
    pos, _ = forward_kinematics(m)
    np.testing.assert_allclose(pos[0], [[0, 0, 2], [0, 1, 2], [0, 2, 2]], atol=1e-12)


def test_nan_names_joint_and_frame() -> None:
    rot = motion().local_rotations_quat_wxyz.copy()
    rot[2, 1, 0] = np.nan
    with pytest.raises(MotionError, match=r"joint 'mid' frame 2.*not finite"):
        motion(local_rotations_quat_wxyz=rot)


def test_non_unit_quaternion_names_joint_and_frame() -> None:
    rot = motion().local_rotations_quat_wxyz.copy()
    rot[3, 2] = [0.5, 0, 0, 0]
    with pytest.raises(MotionError, match=r"joint 'tip' frame 3: rotation is not a unit quaternion \(norm 0.5\)"):
        motion(local_rotations_quat_wxyz=rot)


def test_shapes_are_checked() -> None:
    with pytest.raises(MotionError, match=r"root_translation_m: expected shape \(4, 3\), got \(3, 3\)"):
        motion(root_translation_m=np.zeros((3, 3)))
    with pytest.raises(MotionError, match=r"expected shape \(\*, 3, 4\)"):
        motion(local_rotations_quat_wxyz=np.zeros((4, 2, 4)))


def test_hierarchy_must_be_topological_and_names_unique() -> None:
    with pytest.raises(MotionError, match="expected a joint listed before it"):
        Skeleton(names=("a", "b", "c"), parents=(-1, 2, 0), offsets_m=np.zeros((3, 3)))
    with pytest.raises(MotionError, match="used twice"):
        Skeleton(names=("a", "a"), parents=(-1, 0), offsets_m=np.zeros((2, 3)))
    with pytest.raises(MotionError, match="Invalid joint name 'x'. Valid names"):
        chain().index("x")


def test_arrays_are_immutable_and_not_shared() -> None:
    source = np.zeros((4, 3))
    m = motion(root_translation_m=source)
    source[0, 0] = 5.0  # the caller's array changes; the motion's must not
    assert m.root_translation_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        m.root_translation_m[0, 0] = 1.0


def test_frame_time_is_exact() -> None:
    m = motion(frame_time_s="0.0083333")
    assert m.frame_time_s == Fraction(83333, 10_000_000)
    assert m.fps_exact == Fraction(10_000_000, 83333)
    with pytest.raises(MotionError, match="frame time"):
        motion(frame_time_s=0)
