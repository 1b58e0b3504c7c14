"""Pure-numpy fallback for the C scanner ``_bvhscan`` (same ``scan`` contract, slower).

Used only when the extension was not built; see ``_bvhscan.c`` for the contract.
"""

from __future__ import annotations

import warnings

import numpy as np

_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True


def scan(
    data: bytes, channels: int, columns: np.ndarray, axes: np.ndarray
) -> tuple[bytes, bytes, bytes, int, int, int, float]:
    """Parse whitespace-separated numbers, ``channels`` per non-blank line, and make quaternions."""
    raw = np.frombuffer(data, dtype=np.uint8)
    space = _WHITESPACE[raw]
    starts = np.flatnonzero(~space & np.concatenate(([True], space[:-1])))
    newlines = np.flatnonzero(raw == 10)
    token_lines = np.searchsorted(newlines, starts)
    lines, counts = np.unique(token_lines, return_counts=True)
    wrong = np.flatnonzero(counts != channels)
    if wrong.size:
        i = int(wrong[0])
        return b"", b"", b"", 1, int(lines[i]), int(counts[i]), 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        values = np.fromstring(bytes(data).decode("latin-1"), sep=" ")  # type: ignore[call-overload]
    if values.size != starts.size:
        bad = int(starts[values.size]) if values.size < starts.size else int(starts[-1])
        return b"", b"", b"", 2, int(token_lines[min(values.size, starts.size - 1)]), bad, 0.0
    quats = rotations(values, channels, columns, axes)
    peak = float(np.max(np.abs(values))) if values.size else 0.0  # NaN propagates
    return values.tobytes(), lines.astype(np.int32).tobytes(), quats, 0, 0, 0, peak


def rotations(values: np.ndarray, channels: int, columns: np.ndarray, axes: np.ndarray) -> bytes:
    """Quaternions ``(F, J, 4)`` of the intrinsic Euler angles (degrees) found in ``values``."""
    from mocap.pipeline.rotations import from_euler

    table = np.asarray(values, dtype=np.float64).reshape(-1, channels)
    padded = np.concatenate((table, np.zeros((table.shape[0], 1))), axis=1)  # column -1 reads 0
    angles = np.deg2rad(padded[:, np.asarray(columns)])
    out = np.empty(angles.shape[:2] + (4,))
    for order in {tuple(a) for a in np.asarray(axes).tolist()}:
        joints = [j for j, a in enumerate(np.asarray(axes).tolist()) if tuple(a) == order]
        out[:, joints] = from_euler(angles[:, joints], "".join("XYZ"[i] for i in order))
    return out.tobytes()
