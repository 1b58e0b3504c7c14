"""The FBX reader (ufbx) on every FBX in ../shared/data, and malformed FBX files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.fbx import read_fbx
from mocap.pipeline import InputError, ReadOptions
from mocap.pipeline.kinematics import world_positions

from ..conftest import DATA, run_cli

FBX_DIR = DATA / "fbx"
FBX_FILES = sorted(FBX_DIR.glob("*.fbx"))

# From SOURCES.md: frames, fps, joints + end sites of the deforming skeleton.
EXPECTED = {
    "07_01_cmu.fbx": (317, 120.0, 31, 7),          # 38 bone nodes: the cgspeed skeleton and 7 Blender _end leaves
    "09_11_cmu.fbx": (166, 120.0, 31, 7),
    "maya_kenney_character_7700_binary.fbx": (21, 24.0, 33, 7),  # HipsCtrl tree; the IK/control trees left out
    "maya_human_ik_6100_ascii.fbx": (120, 24.0, 62, 0),
    "max_transformed_skin_6100_ascii.fbx": (101, 30.0, 5, 0),
}


def test_every_corpus_file_is_listed() -> None:
    assert sorted(EXPECTED) == [p.name for p in FBX_FILES]


@pytest.mark.parametrize("path", FBX_FILES, ids=lambda p: p.name)
def test_every_fbx_reads_with_its_skeleton_and_take(path: Path) -> None:
    warnings: list[str] = []
    (motion,) = read_fbx(path, warn=warnings.append)
    frames, fps, joints, sites = EXPECTED[path.name]
    assert (motion.num_frames, motion.fps, motion.skeleton.num_joints, len(motion.skeleton.end_site_parents)) == (frames, fps, joints, sites)
    assert motion.source.format == "fbx" and motion.name == path.stem
    assert not any(n.lower().endswith("_end") for n in motion.skeleton.names)
    if "kenney" in path.name:
        assert not any(n.endswith(("Ctrl", "IK", "Roll")) for n in motion.skeleton.names[1:])


def test_cmu_fbx_declares_centimetres_but_holds_cmu_units_x100() -> None:
    warnings: list[str] = []
    (motion,) = read_fbx(FBX_DIR / "07_01_cmu.fbx", warn=warnings.append)
    assert any("declares cm but the skeleton would be" in w and "cmu_cm" in w for w in warnings)
    height = np.ptp(world_positions(motion)[0, :, 1])
    assert 1.3 < height < 1.9 and motion.source.meters_per_unit == pytest.approx(0.00056444)
    forced = read_fbx(FBX_DIR / "07_01_cmu.fbx", options=ReadOptions(units="cm"))[0]
    assert np.ptp(world_positions(forced)[0, :, 1]) > 20.0  # the declared unit, as asked


def test_human_ik_static_take_is_reported_as_such() -> None:
    warnings: list[str] = []
    (motion,) = read_fbx(FBX_DIR / "maya_human_ik_6100_ascii.fbx", warn=warnings.append)
    assert any("take 'Take 001' is static" in w for w in warnings)
    hips = motion.root_translation_m[0]
    head = world_positions(motion)[0, motion.skeleton.index("Character1_Head")]
    assert hips[1] == pytest.approx(1.0, abs=0.02) and head[1] == pytest.approx(1.65, abs=0.05)  # SOURCES.md


def test_the_box_chain_is_read_up_right_from_z_up() -> None:
    (motion,) = read_fbx(FBX_DIR / "max_transformed_skin_6100_ascii.fbx")
    assert motion.source.up_axis == "z"
    assert motion.skeleton.names == ("Bone001", "Bone002", "Bone003", "Bone004", "Bone005")


def _corrupt(tmp_path: Path) -> dict[str, Path]:
    real = (FBX_DIR / "07_01_cmu.fbx").read_bytes()
    cases = {
        "empty": b"",  # zero length
        "wrong_magic": b"Kaydara FBX Binary  \x00\x1a\x00" + b"\xff" * 64,  # a header, then no version or nodes
        "truncated": real[: len(real) // 3],  # cut in the middle of the node tree
        "not_fbx": b"HIERARCHY\nROOT Hips\n",  # a BVH with an .fbx name
        "corrupted_arrays": real[:20000] + bytes((b ^ 0x5A) for b in real[20000:60000]) + real[60000:],  # compressed arrays scrambled
    }
    out = {}
    for name, data in cases.items():
        out[name] = tmp_path / f"{name}.fbx"
        out[name].write_bytes(data)
    return out


def test_malformed_fbx_files_fail_with_one_line_and_never_crash(tmp_path: Path) -> None:
    files = _corrupt(tmp_path)
    for name, path in files.items():
        with pytest.raises(InputError) as caught:
            read_fbx(path)
        assert str(caught.value).startswith(str(path)) and "\n" not in str(caught.value), name
    result = run_cli("run", *files.values(), "-o", tmp_path / "out", "--no-cache")
    assert result.returncode == 1 and "Traceback" not in result.stderr  # a crash would be a signal, not 1
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["failed"] == len(files)


def test_a_file_without_bones_says_so(tmp_path: Path) -> None:
    path = tmp_path / "cube.fbx"
    path.write_text(
        "; FBX 7.4.0 project file\nFBXHeaderExtension:  {\n FBXHeaderVersion: 1003\n FBXVersion: 7400\n}\n"
        "Objects:  {\n Model: 1, \"Model::Cube\", \"Null\" {\n }\n}\nConnections:  {\n C: \"OO\",1,0\n}\n"
    )
    with pytest.raises(InputError, match="has no skeleton"):
        read_fbx(path)


def test_fbx_runs_through_the_pipeline_and_maps(tmp_path: Path) -> None:
    result = run_cli("run", FBX_DIR, "-o", tmp_path / "out", "--no-cache", "--set", 'pipeline.stages=["import","map","export"]')
    assert result.returncode == 1  # the box chain is refused; the others go through
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    status = {r["clip"]: r["status"] for r in summary["results"]}
    assert status == {"07_01_cmu": "ok", "09_11_cmu": "ok", "maya_kenney_character_7700_binary": "ok", "maya_human_ik_6100_ascii": "ok", "max_transformed_skin_6100_ascii": "failed"}
    assert "not a humanoid skeleton" in summary["failures"][0]["reason"]
    presets = {c: json.loads((tmp_path / "out" / c / "report.json").read_text())["mapping"]["preset"] for c, s in status.items() if s == "ok"}
    assert presets == {"07_01_cmu": "cmu_cgspeed", "09_11_cmu": "cmu_cgspeed", "maya_kenney_character_7700_binary": "unity_humanoid", "maya_human_ik_6100_ascii": "humanik"}


SKINNED = sorted((DATA / "fbx_skinned").glob("*.fbx"))
# From SOURCES.md: the sausages' bone chains (the Blender file's "Top_end" is an end site).
SKINNED_JOINTS = {
    "blender_279_sausage_7400_binary.fbx": ["Bottom", "Middle", "Top"],
    "maya_game_sausage_7500_binary_combined.fbx": ["joint1", "joint2", "joint3", "joint4"],
}


@pytest.mark.parametrize("path", SKINNED, ids=lambda p: p.name)
def test_skinned_files_that_once_crashed_the_reader_inspect_and_are_refused_at_map(path: Path, tmp_path: Path) -> None:
    shown = run_cli("inspect", path, "--json")
    assert shown.returncode == 0, shown.stderr
    info = json.loads(shown.stdout)
    assert info["joints"] == SKINNED_JOINTS[path.name] and info["mesh"] is not None
    assert info["mapping"]["refused"].startswith("map: not a humanoid skeleton")
    ran = run_cli("run", path, "-o", tmp_path / "out", "--no-cache")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert ran.returncode == 1 and summary["failed"] == summary["clips"] >= 1
    assert {f["stage"] for f in summary["failures"]} == {"map"}
    assert all("not a humanoid skeleton" in f["reason"] for f in summary["failures"])


def test_every_fbx_reads_again_and_again_under_a_collector_that_runs_at_every_allocation() -> None:
    # The ufbx bindings miscount their references; converters/fbx/scene.py makes up for it. With the
    # debug allocator (freed memory poisoned) and a collection at every allocation, a miscount shows
    # as a crash of this child process, not of the test run.
    script = (
        "import gc, sys\n"
        "from mocap.converters.fbx import read_fbx\n"
        "gc.set_threshold(1, 1, 1)\n"
        "for _ in range(2):\n"
        "    for path in sys.argv[1:]:\n"
        "        clips = read_fbx(path)\n"
        "        del clips\n"
        "        gc.collect()\n"
        "print('read', len(sys.argv) - 1)\n"
    )
    files = [*FBX_FILES, *SKINNED]
    env = {**os.environ, "PYTHONMALLOC": "debug"}
    done = subprocess.run([sys.executable, "-X", "dev", "-c", script, *map(str, files)], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0 and done.stdout.strip() == f"read {len(files)}", (done.returncode, done.stderr[-2000:])
