"""The mocap command line: demo, run, stage, inspect, exit codes and plain output in logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mocap.converters.bvh import read_bvh
from mocap.pipeline import world_positions

from .conftest import BVH_DIR, WALK, run_cli

RUN = BVH_DIR / "cmu_cgspeed_09_03_run.bvh"


def test_demo_runs_the_default_pipeline_and_says_where(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    result = run_cli("demo", "-o", out, "--cache-dir", tmp_path / "cache", "-v")
    assert result.returncode == 0, result.stderr
    exported = out / "walk" / "walk.bvh"
    assert str(exported) in result.stdout  # -v lists the files written
    (motion,) = read_bvh(exported)
    assert motion.num_frames == 401 and motion.skeleton.num_joints == 18
    summary = json.loads((out / "summary.json").read_text())
    assert summary["succeeded"] == 1 and summary["failed"] == 0
    report = json.loads((out / "walk" / "report.json").read_text())
    assert [s["name"] for s in report["stages"]] == ["import", "map", "track", "export"] and report["motion"]["fps"] == 50.0
    assert report["mapping"]["preset"] == "rig18" and report["tracking"]["fall"] is None


def test_a_batchs_log_has_a_line_per_clip_whatever_it_writes(tmp_path: Path) -> None:
    """A farm's log grows with the clips, not with the files written or the warnings: one line per
    clip (status, frames, stages, headline figures, warnings counted), the progress, the summary;
    -v adds every file and every warning."""
    out = tmp_path / "out"
    args = ("run", WALK, RUN, "-o", out, "--cache-dir", tmp_path / "cache", "--preview", "--set", "stages.preview.width=64",
            "--set", "stages.preview.height=64", "--set", "stages.preview.step=2")
    result = run_cli(*args)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 2 * 2 + 1, lines  # a clip line and a PROGRESS line per clip, the summary
    walk = next(line for line in lines if line.startswith("walk  ok"))
    assert "401 frames" in walk and "5 stages" in walk and "MPJPE" in walk and "no fall" in walk
    summary = json.loads((out / "summary.json").read_text())
    written = sum(len(r["outputs"]) for r in summary["results"])
    assert written > 100  # the preview frames: in summary.json, not in the log
    warnings = sum(r["metrics"]["warnings"] for r in summary["results"])  # counted there, each in its report.json
    assert warnings >= 1 and "warning" not in result.stderr
    assert any(line.endswith(("1 warning", "warnings")) for line in lines)
    verbose = run_cli(*args, "-v")
    assert len(verbose.stdout.splitlines()) >= written and verbose.stderr.count("warning ") == warnings


def test_run_output_is_plain_when_not_a_terminal(tmp_path: Path) -> None:
    result = run_cli("run", BVH_DIR, "-o", tmp_path / "out", "--cache-dir", tmp_path / "cache")
    assert result.returncode == 0, result.stderr
    assert "\x1b[" not in result.stdout and "\r" not in result.stdout  # no progress bar, no colour codes
    assert "8 of 8 clips done" in result.stdout
    for path in BVH_DIR.glob("*.bvh"):
        assert (tmp_path / "out" / path.stem / f"{path.stem}.bvh").is_file()


def test_inspect_json_has_the_documented_keys() -> None:
    result = run_cli("inspect", RUN, "--json")
    assert result.returncode == 0
    info = json.loads(result.stdout)
    assert {"joints", "parents", "frames", "fps", "units", "up_axis"} <= set(info)
    assert info["frames"] == 129 and info["units"] == "cmu" and info["up_axis"] == "y"
    assert info["joints"][0] == "Hips" and info["parents"][0] == -1 and len(info["joints"]) == len(info["parents"]) == 31
    assert abs(info["fps"] - 1 / 0.0083333) < 1e-9
    text = run_cli("inspect", RUN)
    assert text.returncode == 0 and "129 frames" in text.stdout and "LeftUpLeg" in text.stdout


def test_single_stages_chain_through_intermediates(tmp_path: Path) -> None:
    intermediate = tmp_path / "run.mcb"
    first = run_cli("stage", "import", RUN, "-o", intermediate)
    assert first.returncode == 0, first.stderr
    info = json.loads(run_cli("inspect", intermediate, "--json").stdout)
    assert info["format"] == "intermediate" and info["frames"] == 129
    second = run_cli("stage", "export", intermediate, "-o", tmp_path / "exported", "--set", "stages.export.units=m")
    assert second.returncode == 0, second.stderr
    (motion,) = read_bvh(tmp_path / "exported" / "cmu_cgspeed_09_03_run.bvh")
    (original,) = read_bvh(RUN)
    assert motion.source.units == "m"
    assert np.abs(world_positions(motion) - world_positions(original)).max() < 1e-6


def test_usage_errors_exit_2(tmp_path: Path) -> None:
    missing = run_cli("run", tmp_path / "nope.bvh", "-o", tmp_path / "out")
    assert missing.returncode == 2 and "no such file or folder" in missing.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    nothing = run_cli("run", empty, "-o", tmp_path / "out")
    assert nothing.returncode == 2 and "no readable files" in nothing.stderr
    junk = tmp_path / "junk.mcb"
    junk.write_bytes(b"not a bundle")
    bad = run_cli("stage", "export", junk, "-o", tmp_path / "x")
    assert bad.returncode == 2 and "expected an intermediate written by `mocap stage`" in bad.stderr
    unknown = run_cli("stage", "smooth", RUN, "-o", tmp_path / "x.mcb")
    assert unknown.returncode == 2 and "Invalid stage 'smooth': not installed. Available stages: ['export', 'import', 'map', 'preview', 'track']" in unknown.stderr


def test_debug_shows_the_traceback_only_when_asked(tmp_path: Path) -> None:
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT a\n{\n")
    quiet = run_cli("stage", "import", bad, "-o", tmp_path / "x.mcb")
    assert quiet.returncode == 1 and "Traceback" not in quiet.stderr
    assert quiet.stderr.strip() == f"mocap: error: {bad}:3: unexpected end of the hierarchy, expected '}}'"
    loud = run_cli("stage", "import", bad, "-o", tmp_path / "x.mcb", "--debug")
    assert loud.returncode == 1 and "Traceback" in loud.stderr


def test_a_terminal_gets_progress_bars_per_stage_and_no_progress_lines(tmp_path: Path) -> None:
    import os
    import pty
    import select
    import subprocess

    from .conftest import MOCAP

    master, slave = pty.openpty()
    command = [*MOCAP, "run", str(BVH_DIR), "-o", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache"), "-j", "2",
               "--set", 'pipeline.stages=["import","map","export"]']
    process = subprocess.Popen(command, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    shown = b""
    while select.select([master], [], [], 120)[0]:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the other end closed
            break
        if not chunk:
            break
        shown += chunk
    assert process.wait(timeout=60) == 0
    text = shown.decode(errors="replace")
    for bar in ("clips", "  import", "  map", "  export"):  # the overall bar and one per stage
        assert bar in text
    assert "files/min" in text and "stage runs cached" in text and "failed" in text
    assert "PROGRESS:" not in text  # those are for logs


def test_a_closed_output_pipe_ends_inspect_quietly(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before mocap writes a line (``mocap inspect F | head`` once head has its lines)
    try:
        result = subprocess.run([sys.executable, "-m", "mocap.pipeline.cli", "inspect", str(RUN)], stdout=write_end,
                                stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert (result.returncode, result.stderr) == (141, "")  # quiet, with the status SIGPIPE would give


def test_a_report_that_cannot_be_written_is_a_warning(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "walk" / "report.json").mkdir(parents=True)  # a folder where the report goes
    result = run_cli("run", WALK, "-o", out, "--no-cache", "--set", 'pipeline.stages=["import","export"]', "-v")
    assert result.returncode == 0, result.stderr
    assert f"warning walk: report: cannot write {out / 'walk' / 'report.json'}" in result.stderr
    assert json.loads((out / "summary.json").read_text())["succeeded"] == 1  # the summary still has the clip
