"""Rotation math checked against scipy (an independent implementation) and against hand results."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.pipeline import rotations as rot

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def _same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest component difference up to the sign of each quaternion."""
    return float(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)).max())


@pytest.mark.parametrize("order", ORDERS)
def test_from_euler_matches_scipy_intrinsic(order: str) -> None:
    angles = np.random.default_rng(3).uniform(-math.pi, math.pi, (500, 3))
    ours = rot.from_euler(angles, order)
    theirs = rot.xyzw_to_wxyz(Rotation.from_euler(order, angles).as_quat())
    assert _same_rotation(ours, theirs) < 1e-12


@pytest.mark.parametrize("order", ORDERS)
def test_to_euler_inverts_from_euler_including_gimbal_lock(order: str) -> None:
    q = rot.normalize(np.random.default_rng(4).normal(size=(500, 4)))
    assert _same_rotation(rot.from_euler(rot.to_euler(q, order), order), q) < 1e-12
    locked = np.array([[0.4, math.pi / 2, -0.3], [1.1, -math.pi / 2, 0.2]])
    ql = rot.from_euler(locked, order)
    assert _same_rotation(rot.from_euler(rot.to_euler(ql, order), order), ql) < 1e-9


def test_rotate_matches_matrix_and_hand_result() -> None:
    q = rot.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(math.pi / 2))
    np.testing.assert_allclose(rot.rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=1e-15)
    qs = rot.normalize(np.random.default_rng(5).normal(size=(50, 4)))
    v = np.random.default_rng(6).normal(size=(50, 3))
    np.testing.assert_allclose(rot.rotate(qs, v), np.einsum("nij,nj->ni", rot.to_matrix(qs), v), atol=1e-12)


def test_multiply_composes_like_matrices() -> None:
    a = rot.normalize(np.random.default_rng(7).normal(size=(20, 4)))
    b = rot.normalize(np.random.default_rng(8).normal(size=(20, 4)))
    np.testing.assert_allclose(rot.to_matrix(rot.multiply(a, b)), rot.to_matrix(a) @ rot.to_matrix(b), atol=1e-12)
    assert _same_rotation(rot.from_matrix(rot.to_matrix(a)), a) < 1e-12


def test_bad_order_is_rejected() -> None:
    with pytest.raises(ValueError, match="rotation order"):
        rot.from_euler(np.zeros(3), "XQY")


def test_to_euler_is_bitwise_reproducible_on_strided_input() -> None:
    # Strided views (a joint's column of an (F, J, 4) array) once gave last-bit differences from
    # call to call depending on where temporaries landed; the stage outputs must repeat exactly.
    rng = np.random.default_rng(7)
    q = rot.normalize(rng.normal(size=(400, 18, 4)))[:, 5]
    first = rot.to_euler(q, "XYZ")
    keep: list[np.ndarray] = []
    for _ in range(2000):
        keep.append(np.empty(int(rng.integers(1, 20000)))[int(rng.integers(0, 8)) :])  # move the heap around
        if len(keep) > 50:
            keep.pop(int(rng.integers(0, 50)))
        np.testing.assert_array_equal(rot.to_euler(q, "XYZ"), first)
