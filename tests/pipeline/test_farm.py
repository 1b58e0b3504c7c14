"""Farm jobs: an Open Job Description template that `openjd check` accepts and `openjd run` runs
end to end with its defaults, Deadline job files, shard summaries merged, and farm-friendly output."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

from ..conftest import DATA, REPO, run_cli

OPENJD = Path(sys.executable).with_name("openjd")
INPUTS = [REPO / "configs" / "motions" / "walk.bvh", DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh", DATA / "fbx" / "07_01_cmu.fbx"]


def test_an_openjd_job_passes_the_check_and_runs_end_to_end(tmp_path: Path) -> None:
    job = tmp_path / "job"
    result = run_cli("farm", "openjd", *INPUTS, "-o", job, "--tasks", "2", "--no-cache", "--set", 'stages.export.formats=["bvh","glb"]')
    assert result.returncode == 0, result.stderr
    template = job / "template.json"
    check = subprocess.run([str(OPENJD), "check", str(template)], capture_output=True, text=True, timeout=120)
    assert check.returncode == 0 and "passes validation checks" in check.stdout, check.stdout + check.stderr
    # Every job parameter has a default: no -p needed. The last step brings in the first.
    done = subprocess.run([str(OPENJD), "run", str(template), "--step", "Summary", "--run-dependencies"], capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert done.returncode == 0 and "Session ended successfully" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    summary = json.loads((job / "out" / "summary.json").read_text())
    assert summary["shards"] == 2 and summary["succeeded"] == 3 and summary["failed"] == 0
    for name in ("walk", "cmu_cgspeed_09_03_run", "07_01_cmu"):
        assert (job / "out" / name / f"{name}.glb").is_file()


def test_deadline_job_files_run_as_a_frame_per_shard(tmp_path: Path) -> None:
    job = tmp_path / "job"
    out = tmp_path / "out"
    assert run_cli("farm", "deadline", *INPUTS, "-o", job, "--out", out, "--tasks", "3", "--no-cache", "--set", 'pipeline.stages=["import","export"]').returncode == 0
    info = dict(line.split("=", 1) for line in (job / "job_info.job").read_text().splitlines() if line)
    plugin = dict(line.split("=", 1) for line in (job / "plugin_info.job").read_text().splitlines() if line)
    assert info["Plugin"] == "CommandLine" and info["Frames"] == "1-3" and info["ChunkSize"] == "1"
    assert Path(plugin["Executable"]) == Path(sys.executable) and "--shard '<STARTFRAME>/3'" in plugin["Arguments"]
    for frame in (1, 2, 3):  # what Deadline's CommandLine plug-in runs for each frame
        arguments = shlex.split(plugin["Arguments"].replace("<STARTFRAME>", str(frame)))
        assert subprocess.run([plugin["Executable"], *arguments], capture_output=True, timeout=600).returncode == 0
    merged = run_cli("farm", "merge", out, "--shards", "3")
    assert merged.returncode == 0, merged.stderr
    assert json.loads((out / "summary.json").read_text())["succeeded"] == 3


def test_merging_before_every_shard_is_done_says_which(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert run_cli("run", *INPUTS[:2], "-o", out, "--no-cache", "--shard", "1/2", "--set", 'pipeline.stages=["import","export"]').returncode == 0
    result = run_cli("farm", "merge", out, "--shards", "2")
    assert result.returncode == 2 and "summary-shard-2-of-2.json: missing; shard 2 of 2 has not finished" in result.stderr


def test_progress_lines_and_json_lines_for_farm_logs(tmp_path: Path) -> None:
    log = tmp_path / "log.jsonl"
    result = run_cli("run", *INPUTS, "-o", tmp_path / "out", "--no-cache", "--log-json", log, "--set", 'pipeline.stages=["import","export"]')
    assert result.returncode == 0, result.stderr
    assert [line for line in result.stdout.splitlines() if line.startswith("PROGRESS:")] == ["PROGRESS: 33%", "PROGRESS: 66%", "PROGRESS: 100%"]
    events = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["event"] for e in events] == ["clip", "clip", "clip", "summary"]
    assert {e["clip"] for e in events[:3]} == {"walk", "cmu_cgspeed_09_03_run", "07_01_cmu"} and events[-1]["succeeded"] == 3


def test_an_unreachable_scheduler_is_a_retryable_exit_3(tmp_path: Path) -> None:
    result = run_cli("run", INPUTS[0], "-o", tmp_path / "out", "--no-cache", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9")
    assert result.returncode == 3 and "cannot reach the Dask scheduler" in result.stderr
