"""The compiled per-frame kernels agree with the NumPy functions they stand in for."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.pipeline import kernels as k
from mocap.pipeline import rotations as rot
from mocap.pipeline.joints import compose_angles, split_angles

RNG = np.random.default_rng(3)
QUATS = rot.normalize(RNG.normal(size=(300, 4)))


def test_quaternion_and_matrix_math_match_rotations() -> None:
    v = RNG.normal(size=(300, 3))
    for q, p, x in zip(QUATS, QUATS[::-1], v):
        q_t, p_t, x_t = tuple(q), tuple(p), tuple(x)
        np.testing.assert_allclose(k.qmul(q_t, p_t), rot.multiply(q, p), atol=1e-14)
        np.testing.assert_allclose(k.qrot(q_t, x_t), rot.rotate(q, x), atol=1e-13)
        m = k.q_to_m(q_t)
        np.testing.assert_allclose(np.array(m).T, rot.to_matrix(q), atol=1e-14)  # columns
        np.testing.assert_allclose(k.m_to_q(m), rot.from_matrix(rot.to_matrix(q)), atol=1e-12)


def test_axes_frame_matches_the_geometry_module() -> None:
    from mocap.stages.map.geometry import axes_frame

    a, b = RNG.normal(size=(200, 3)), RNG.normal(size=(200, 3))
    b[:20] = a[:20] * 2.0  # secondary along the primary: the spare axis
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.array(k.axes_frame(tuple(x), tuple(y))).T, axes_frame(x, y), atol=1e-12)


@pytest.mark.parametrize("axes", [[[1, 0, 0], [0, -1, 0], [0, 0, -1]], [[0, 0, 1], [1, 0, 0], [0, 1, 0]], [[-1, 0, 0], [0, 0, 1]], [[0, -1, 0]]])
def test_joint_angles_match_split_angles_with_limits(axes: list[list[float]]) -> None:
    dof_axes = np.array(axes, dtype=np.float64)
    count = len(dof_axes)
    lower, upper = -np.linspace(0.5, 1.7, count), np.linspace(0.3, 1.5, count)
    expected = split_angles(QUATS[:, None], np.zeros(count, dtype=int), dof_axes, limits=(lower, upper))
    # the rig's joint tables, this joint as bone 1 of two
    tables = [np.zeros((2, 3, 3)), np.zeros((2, 3), dtype=np.int64), np.ones((2, 3)), np.zeros((2, 3)), np.zeros((2, 3))]
    tables[0][1, :count] = dof_axes
    for table, row in zip(tables[1:], k.joint_spec(dof_axes, lower, upper)):
        table[1] = row
    axes_table, letters, signs, low, high = tables
    counts = np.array([0, count], dtype=np.int64)
    for q, want in zip(QUATS, expected):
        got = k.bone_angles(tuple(q), 1, axes_table, letters, signs, low, high, counts)
        np.testing.assert_allclose(got[:count], want, atol=1e-9)
        back = k.bone_compose(got, 1, axes_table, counts)
        np.testing.assert_allclose(back, compose_angles(want[None], np.zeros(count, dtype=int), dof_axes, 1)[0, 0], atol=1e-9)


def test_forward_kinematics_matches_joint_by_joint_quaternion_products() -> None:
    from mocap.pipeline.kinematics import _chain

    parents = (-1, 0, 1, 1, 0, 4, 5, 2)
    local = rot.normalize(RNG.normal(size=(40, 8, 4)))
    pos = RNG.normal(size=(40, 8, 3))
    world_pos, world_rot = _chain(parents, local, pos)
    want_pos, want_rot = np.empty_like(pos), np.empty_like(local)
    for j, p in enumerate(parents):
        if p < 0:
            want_rot[:, j], want_pos[:, j] = local[:, j], pos[:, j]
        else:
            want_rot[:, j] = rot.multiply(want_rot[:, p], local[:, j])
            want_pos[:, j] = want_pos[:, p] + rot.rotate(want_rot[:, p], pos[:, j])
    np.testing.assert_allclose(world_pos, want_pos, atol=1e-12)
    np.testing.assert_allclose(world_rot, want_rot, atol=1e-12)
    # One pose (the rest pose's shape) as well as a clip's frames.
    one_pos, one_rot = _chain(parents, local[0], pos[0])
    np.testing.assert_allclose(one_pos, want_pos[0], atol=1e-12)


def test_world_points_in_one_pass_match_joints_then_end_sites() -> None:
    """The one-pass kernel the map stage reads a clip's pose with gives exactly what forward
    kinematics and the end sites give apart, on a real skeleton with end sites."""
    from mocap.converters.bvh import read_bvh
    from mocap.pipeline.kinematics import end_site_positions, forward_kinematics, world_points

    from ..conftest import CMU_WALK

    motion = read_bvh(CMU_WALK)[0]
    assert motion.skeleton.end_site_parents
    points, world_rot = world_points(motion)
    pos, want_rot = forward_kinematics(motion)
    joints = motion.skeleton.num_joints
    assert np.array_equal(points[:, :joints], pos) and np.array_equal(world_rot, want_rot)
    assert np.array_equal(points[:, joints:], end_site_positions(motion.skeleton, pos, want_rot))


@pytest.mark.parametrize("n", [1, 2, 3, 20, 171, 1000])
def test_percentile_and_planted_match_numpy(n: int) -> None:
    from mocap.pipeline.contact import PLANTED_HEIGHT_M, PLANTED_SPEED_M_S, percentile, planted

    values = RNG.normal(size=n)
    for q in (2.0, 5.0, 50.0, 95.0, 99.0):
        assert percentile(values, q) == float(np.percentile(values, q))
    ankle = np.cumsum(RNG.normal(scale=0.001, size=(n, 3)), axis=0)  # about 0.15 m/s: some frames are slow enough
    ankle[:, 1] = np.abs(RNG.normal(scale=0.05, size=n))
    speed = np.zeros(n)
    if n > 1:
        speed[1:] = np.hypot(*np.diff(ankle[:, [0, 2]], axis=0).T) / 0.01
        speed[0] = speed[1]
    want = (speed < PLANTED_SPEED_M_S) & (ankle[:, 1] < np.percentile(ankle[:, 1], 5.0) + PLANTED_HEIGHT_M)
    np.testing.assert_array_equal(planted(ankle, 0.01), want)
    assert 0 < want.sum() < n or n < 20  # the case tells planted from unplanted frames


def test_whole_clip_angles_match_numpy_euler_angles_and_compose_back() -> None:
    """split_angles without limits (compiled over the clip) against NumPy's Euler decomposition
    unwrapped over the frames, and compose_angles against quaternion products of the hinges."""
    frames = 200
    walk = np.cumsum(RNG.normal(scale=0.3, size=(frames, 3, 4)), axis=0)  # a rotation per bone that turns on and on
    local = rot.normalize(np.concatenate([rot.identity((frames, 1)), walk], axis=1))
    dof_bone = np.array([1, 1, 1, 2, 2, 3])
    dof_axes = np.array([[0, 1, 0], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1]], dtype=np.float64)
    angles = split_angles(local, dof_bone, dof_axes)
    euler = np.unwrap(rot.to_euler(local[:, 1], "YZX"), axis=0)
    np.testing.assert_allclose(angles[:, :3], euler * [1, -1, 1], atol=1e-9)
    assert np.max(np.abs(np.diff(angles[:, :3], axis=0))) < np.pi  # continuous: turns past a half never wrap back
    np.testing.assert_allclose(angles[:, 3:5], np.unwrap(rot.to_euler(local[:, 2], "XYZ"), axis=0)[:, :2] * [-1, 1], atol=1e-9)
    twist = 2.0 * np.arctan2(-local[:, 3, 3], local[:, 3, 0])
    np.testing.assert_allclose(angles[:, 5], np.angle(np.exp(1j * twist)), atol=1e-12)
    assert np.all(np.abs(angles[:, 5]) <= np.pi)
    back = compose_angles(angles, dof_bone, dof_axes, 4)
    np.testing.assert_allclose(back[:, 0], rot.identity((frames,)), atol=0)
    same = np.abs(np.sum(back[:, 1] * local[:, 1], axis=-1))  # a ball joint's three angles give its rotation back
    np.testing.assert_allclose(same, 1.0, atol=1e-12)
    hinges = [rot.from_axis_angle(dof_axes[d], angles[:, d]) for d in range(6)]
    np.testing.assert_allclose(back[:, 2], rot.multiply(hinges[3], hinges[4]), atol=1e-12)
    np.testing.assert_allclose(back[:, 3], hinges[5], atol=1e-12)
