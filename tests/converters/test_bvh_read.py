"""Every real BVH in ../shared/data reads, with the facts SOURCES.md states about it."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from mocap.converters import _bvhscan_numpy, bvh
from mocap.pipeline import world_positions

from ..conftest import BVH_DIR, BVH_FILES

# file: (frames, joints, units, frame time as written) from ../shared/data/SOURCES.md
FACTS = {
    "cmu_cgspeed_02_01_walk.bvh": (344, 31, "cmu", ".0083333"),
    "cmu_cgspeed_09_03_run.bvh": (129, 31, "cmu", ".0083333"),
    "cmu_cgspeed_01_01_jump.bvh": (2752, 31, "cmu", ".0083333"),
    "cmu_3dsmax_131_01_walk.bvh": (994, 31, "cmu", ".0083333"),
    "cmu_3dsmax_scaled_131_03_hop_meters.bvh": (1248, 31, "m", "0.008333"),
    "Boxing_Toes.bvh": (3070, 21, "cm", "0.010000"),  # header says 3069: the data wins
    "mocapbank_sit_stand.bvh": (455, 19, "cm", "0.033333"),
    "bvhtoolbox_walk01.bvh": (101, 19, "cm", "0.0416667"),
}


def test_facts_cover_the_corpus() -> None:
    assert sorted(FACTS) == sorted(p.name for p in BVH_FILES)


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_reads_with_the_documented_facts(path: Path) -> None:
    warnings: list[str] = []
    (motion,) = bvh.read_bvh(path, warn=warnings.append)
    frames, joints, units, frame_time = FACTS[path.name]
    assert motion.num_frames == frames
    assert motion.skeleton.num_joints == joints
    assert motion.source.units == units
    assert motion.frame_time_s == Fraction(frame_time)
    # In meters, +Y up, a person is 1.3 to 2 m tall from toes to head in the rest pose.
    pos = world_positions(motion)
    assert np.all(np.isfinite(pos))
    rest_height = np.ptp(pos[0, :, 1])
    assert 1.0 < rest_height < 2.1, rest_height
    if path.name == "Boxing_Toes.bvh":
        assert any("Frames: 3069" in w and "3070" in w for w in warnings)
    else:
        assert warnings == []


def test_mixed_rotation_orders_are_kept_per_joint() -> None:
    (motion,) = bvh.read_bvh(BVH_DIR / "cmu_3dsmax_131_01_walk.bvh")
    orders = dict(zip(motion.skeleton.names, motion.source.rotation_orders))
    assert orders["LeftShoulder"] == "ZXY" and orders["LeftElbow"] == "ZXY"
    assert orders["LeftHip"] == "ZYX" and orders["Hips"] == "ZYX"


def test_scaled_file_in_meters_matches_its_cmu_unit_sibling_in_size() -> None:
    (meters,) = bvh.read_bvh(BVH_DIR / "cmu_3dsmax_scaled_131_03_hop_meters.bvh")
    (cmu,) = bvh.read_bvh(BVH_DIR / "cmu_3dsmax_131_01_walk.bvh")
    np.testing.assert_allclose(meters.skeleton.offsets_m, cmu.skeleton.offsets_m, atol=2e-6)


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_c_and_numpy_scanners_agree(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert bvh.SCANNER == "c", "the C scanner was not built: `pip install -e .` compiles it"
    (fast,) = bvh.read_bvh(path)
    monkeypatch.setattr(bvh, "_scanner", _bvhscan_numpy)
    (slow,) = bvh.read_bvh(path)
    np.testing.assert_array_equal(fast.local_rotations_quat_wxyz, slow.local_rotations_quat_wxyz)
    np.testing.assert_array_equal(fast.root_translation_m, slow.root_translation_m)


def test_declared_units_and_z_up(tmp_path: Path) -> None:
    (walk,) = bvh.read_bvh(BVH_DIR / "bvhtoolbox_walk01.bvh", bvh.ReadOptions(units="inch"))
    assert walk.source.units == "inch" and walk.source.meters_per_unit == 0.0254
    # The same file written Z-up reads back, auto-detected, with the same world positions.
    (cm,) = bvh.read_bvh(BVH_DIR / "bvhtoolbox_walk01.bvh")
    out = tmp_path / "zup.bvh"
    bvh.write_bvh(cm, out, bvh.WriteOptions(up_axis="z"))
    warnings: list[str] = []
    (back,) = bvh.read_bvh(out, warn=warnings.append)
    assert back.source.up_axis == "z" and any("Z-up" in w for w in warnings)
    np.testing.assert_allclose(world_positions(back), world_positions(cm), atol=1e-6)
