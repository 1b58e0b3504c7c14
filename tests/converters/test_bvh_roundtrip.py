"""read -> write -> read is lossless, and the written file keeps the source's layout."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mocap.converters import bvh
from mocap.pipeline import world_positions

from ..conftest import BVH_FILES


def _header(text: str) -> list[str]:
    lines = [" ".join(line.split()) for line in text.replace("\r", "").split("\n")]
    return lines[: lines.index("MOTION")]


def _numbers(line: str) -> list[float]:
    return [float(x) for x in line.split()[1:]]


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_round_trip_is_lossless(path: Path, tmp_path: Path) -> None:
    (first,) = bvh.read_bvh(path)
    out = tmp_path / path.name
    bvh.write_bvh(first, out)
    (second,) = bvh.read_bvh(out)
    assert second.skeleton.names == first.skeleton.names
    assert second.skeleton.parents == first.skeleton.parents
    assert second.source.channels == first.source.channels
    assert second.source.units == first.source.units
    assert second.frame_time_s == first.frame_time_s
    assert second.num_frames == first.num_frames
    assert np.max(np.abs(world_positions(second) - world_positions(first))) < 1e-6

    # The header is the source's, token for token, up to how numbers are spelled.
    original, written = _header(path.read_text(encoding="latin-1")), _header(out.read_text())
    assert len(original) == len(written)
    for a, b in zip(original, written):
        if a.split()[0] in ("OFFSET",):
            assert np.allclose(_numbers(a), _numbers(b), atol=1e-9)
        else:
            assert a == b
    frame_time = re.search(r"Frame Time:\s*(\S+)", out.read_text()).group(1)  # type: ignore[union-attr]
    assert float(frame_time) == float(re.search(r"Frame Time:\s*(\S+)", path.read_text(encoding="latin-1")).group(1))  # type: ignore[union-attr]


def test_explicit_units_on_write(tmp_path: Path) -> None:
    (walk,) = bvh.read_bvh(BVH_FILES[0])
    out = tmp_path / "m.bvh"
    bvh.write_bvh(walk, out, bvh.WriteOptions(units="m"))
    (back,) = bvh.read_bvh(out, bvh.ReadOptions(units="m"))
    assert np.max(np.abs(world_positions(back) - world_positions(walk))) < 1e-6
