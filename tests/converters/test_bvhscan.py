"""The C scanner against Python's own float() and against the numpy fallback, on inputs built to
cross its thread-chunk boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.converters import _bvhscan, _bvhscan_numpy

NO_ROTATIONS = np.full((1, 3), -1, dtype=np.int32)
AXES = np.zeros((1, 3), dtype=np.int32)


def table(scanner, data: bytes, channels: int):  # type: ignore[no-untyped-def]
    values, rows, quats, error, line, where, peak = scanner.scan(data, channels, NO_ROTATIONS, AXES)
    return np.frombuffer(values).reshape(-1, channels), np.frombuffer(rows, dtype=np.int32), error, line, where, peak


def test_numbers_are_correctly_rounded_like_python_float() -> None:
    rng = np.random.default_rng(11)
    numbers = rng.uniform(-2000, 2000, 60_000) * 10.0 ** rng.integers(-12, 12, 60_000)
    tokens = [repr(float(x)) if i % 3 == 0 else f"{x:.6f}" if i % 3 == 1 else f"{x:.9e}" for i, x in enumerate(numbers)]
    tokens += ["-9.23872e-007", "1e-400", "1.7976931348623157e308", "+.5", "-0", "nan", "inf", "12345678901234567890123"]
    tokens += ["0"] * (-len(tokens) % 8)
    text = "\n".join(" ".join(tokens[i : i + 8]) for i in range(0, len(tokens), 8)).encode()
    values, *_ = table(_bvhscan, text, 8)
    expected = np.array([float(t) for t in tokens]).reshape(-1, 8)
    assert np.array_equal(values, expected, equal_nan=True)
    assert np.array_equal(np.signbit(values), np.signbit(expected))


def test_blank_lines_and_line_numbers_across_threads() -> None:
    lines = []
    for i in range(60_000):  # well over the size that is split across threads
        lines.append(f"{i} {i * 0.5} -{i}")
        if i % 997 == 0:
            lines.append("   \t")
    data = "\r\n".join(lines).encode()
    values, rows, error, *_ , peak = table(_bvhscan, data, 3)
    slow, slow_rows, *_ = table(_bvhscan_numpy, data, 3)
    assert error == 0 and values.shape == (60_000, 3)
    assert np.array_equal(values, slow) and np.array_equal(rows, slow_rows)
    assert [lines[r].split()[0] for r in rows[[0, 1, 12345, -1]]] == ["0", "1", "12345", "59999"]
    assert peak == 59999.0


@pytest.mark.parametrize("bad_line", [10, 45_000])
def test_errors_point_at_the_first_bad_line(bad_line: int) -> None:
    lines = [f"{i} 1 2" for i in range(50_000)]
    lines[bad_line] = "1 2"
    _, _, error, line, where, _ = table(_bvhscan, "\n".join(lines).encode(), 3)
    assert (error, line, where) == (1, bad_line, 2)
    lines[bad_line] = "1 x2 3"
    data = "\n".join(lines).encode()
    _, _, error, line, where, _ = table(_bvhscan, data, 3)
    assert (error, line) == (2, bad_line) and data[where : where + 2] == b"x2"


def test_rotations_match_the_numpy_conversion() -> None:
    rng = np.random.default_rng(12)
    angles = rng.uniform(-360, 360, (500, 9))
    angles[::7, 4] = 0.0
    data = "\n".join(" ".join(f"{a:.6f}" for a in row) for row in angles).encode()
    columns = np.array([[0, 1, 2], [3, 4, -1], [8, 7, 6]], dtype=np.int32)
    axes = np.array([[2, 0, 1], [1, 0, 2], [0, 1, 2]], dtype=np.int32)
    fast = np.frombuffer(_bvhscan.scan(data, 9, columns, axes)[2]).reshape(500, 3, 4)
    slow = np.frombuffer(_bvhscan_numpy.scan(data, 9, columns, axes)[2]).reshape(500, 3, 4)
    assert np.abs(fast - slow).max() < 1e-14
