"""A corpus of deliberately invalid BVH files; each must fail with one line naming file and line.

Every entry says why it must fail. They are made from a small valid file so that each differs from
a good file in exactly one way.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mocap.converters import bvh
from mocap.pipeline import InputError

from ..conftest import BVH_DIR, run_cli

GOOD = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 90 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 60 0
\t\t}
\t}
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 10 -5 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT LeftLeg
\t\t{
\t\t\tOFFSET 0 -42 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 -43 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.033333
0 90 0 0 0 0 1 2 3 4 5 6 7 8 9
0 91 0 0 0 0 1 2 3 4 5 6 7 8 9
0 92 0 0 0 0 1 2 3 4 5 6 7 8 9
"""
LINES = GOOD.split("\n")


def replace_line(number: int, text: str) -> str:
    lines = list(LINES)
    lines[number - 1] = text
    return "\n".join(lines)


# (name, content, expected line, expected words in the message, why it must fail)
CORPUS: list[tuple[str, str | bytes, int, str]] = [
    # Cut inside the hierarchy: the joint's block never closes.
    ("truncated", "\n".join(LINES[:12]), 12, "unexpected end of the hierarchy"),
    # A hierarchy with no motion at all.
    ("no_motion", "\n".join(LINES[:29]), 29, "no MOTION section"),
    # Frame line 2 has one value too few for the 15 channels.
    ("short_line", replace_line(34, "0 91 0 0 0 0 1 2 3 4 5 6 7 8"), 34, "expected 15 values on this frame line"),
    # Frame line 3 has one value too many.
    ("long_line", replace_line(35, "0 92 0 0 0 0 1 2 3 4 5 6 7 8 9 10"), 35, "got 16"),
    # NaN in a rotation channel.
    ("nan", replace_line(34, "0 91 0 0 0 0 1 nan 3 4 5 6 7 8 9"), 34, "not a usable number"),
    # A word where a number belongs.
    ("non_numeric", replace_line(33, "0 90 0 0 0 0 1 2 three 4 5 6 7 8 9"), 33, "expected a number, got 'three'"),
    # Overflowing and absurd values: corruption, not motion.
    ("huge_value", replace_line(35, "0 92 0 0 0 0 1 2 3 4 5 1e300 7 8 9"), 35, "not a usable number"),
    ("infinite_offset", replace_line(8, "\t\tOFFSET 0 1e999 0"), 8, "expected a finite value"),
    # Nothing at all.
    ("empty", "", 1, "file is empty"),
    # Random binary bytes with a .bvh name.
    ("binary_junk", bytes(range(256)) * 8, 1, "binary data"),
    # Not a BVH: no HIERARCHY keyword.
    ("not_bvh", "ROOT Hips\n{\n}\n", 1, "expected 'HIERARCHY'"),
    # A channel name no BVH knows.
    ("bad_channel", replace_line(9, "\t\tCHANNELS 3 Zrotation Xrotation Wrotation"), 9, "unknown channel 'Wrotation'"),
    # The same channel twice.
    ("duplicate_channel", replace_line(9, "\t\tCHANNELS 3 Zrotation Zrotation Yrotation"), 9, "listed twice"),
    # A frame time that is not a positive number.
    ("bad_frame_time", replace_line(32, "Frame Time: -1"), 32, "Frame Time"),
    # A frame count that is not a number.
    ("bad_frames", replace_line(31, "Frames: many"), 31, "Frames: expected a whole number"),
    # MOTION with a header but no frame lines.
    ("no_frames", "\n".join(LINES[:32]) + "\n", 33, "no frame data"),
]


def write_corpus(folder: Path) -> dict[str, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, content, _, _ in CORPUS:
        path = folder / f"{name}.bvh"
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        paths[name] = path
    return paths


def test_the_good_base_file_reads(tmp_path: Path) -> None:
    path = tmp_path / "good.bvh"
    path.write_text(GOOD)
    (motion,) = bvh.read_bvh(path)
    assert motion.num_frames == 3 and motion.skeleton.names == ("Hips", "Chest", "LeftUpLeg", "LeftLeg")


@pytest.mark.parametrize("name,content,line,words", CORPUS, ids=[c[0] for c in CORPUS])
def test_each_invalid_file_fails_with_file_and_line(name: str, content: str | bytes, line: int, words: str, tmp_path: Path) -> None:
    path = write_corpus(tmp_path)[name]
    with pytest.raises(InputError) as info:
        bvh.read_bvh(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert words in message
    assert "\n" not in message


def test_batch_reports_each_bad_file_and_finishes_the_good_ones(tmp_path: Path) -> None:
    inputs = tmp_path / "inputs"
    paths = write_corpus(inputs)
    good = BVH_DIR / "cmu_cgspeed_09_03_run.bvh"
    (inputs / good.name).write_bytes(good.read_bytes())
    out = tmp_path / "out"
    result = run_cli("run", inputs, "-o", out, "--cache-dir", tmp_path / "cache")
    assert result.returncode == 1
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    failed_lines = [line for line in result.stderr.splitlines() if line.startswith("FAILED")]
    assert len(failed_lines) == len(CORPUS)
    for name, _, line, words in CORPUS:
        assert any(f"{paths[name]}:{line}: " in entry and words in entry for entry in failed_lines), name
    assert (out / "cmu_cgspeed_09_03_run" / "cmu_cgspeed_09_03_run.bvh").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == len(CORPUS) and summary["succeeded"] == 1
    assert {Path(f["file"]).stem for f in summary["failures"]} == {c[0] for c in CORPUS}
    assert all(f["stage"] == "import" and f["reason"] for f in summary["failures"])
    # A failed clip gets its report too, with the same one-line reason.
    report = json.loads((out / "nan" / "report.json").read_text())
    assert report["status"] == "failed" and "not a usable number" in report["reason"]
