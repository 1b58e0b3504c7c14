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


def _printed_command(stdout: str) -> list[str]:
    (line,) = [line for line in stdout.splitlines() if line.startswith("run it here with: ")]
    command = shlex.split(line.removeprefix("run it here with: "))
    assert command[0] == "openjd"
    return [str(OPENJD), *command[1:]]


def test_an_openjd_bundle_with_results_outside_it_passes_the_check_and_runs_as_documented(tmp_path: Path) -> None:
    takes = tmp_path / "my takes"
    takes.mkdir()
    for path in INPUTS:
        (takes / path.name).write_bytes(path.read_bytes())
    job, results = tmp_path / "job dir", tmp_path / "else where" / "res"
    result = run_cli("farm", "openjd", takes, "-o", job, "--out", results, "--tasks", "2", "--no-cache",
                     "--set", 'stages.export.formats=["bvh","glb"]', cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    template = job / "template.json"
    check = subprocess.run([str(OPENJD), "check", str(template)], capture_output=True, text=True, timeout=120)
    assert check.returncode == 0 and "passes validation checks" in check.stdout, check.stdout + check.stderr
    # Deadline Cloud's bundle layout: the values the user gave, beside the template.
    values = {v["name"]: v["value"] for v in json.loads((job / "parameter_values.json").read_text())["parameterValues"]}
    assert values["OutDir"] == str(results) and values["Input1"] == str(takes)
    parameters = {p["name"]: p for p in json.loads(template.read_text())["parameterDefinitions"]}
    assert parameters["OutDir"]["type"] == "PATH" and "default" not in parameters["OutDir"]  # outside the bundle: no default
    assert parameters["Input1"]["type"] == "PATH" and parameters["Input1"]["dataFlow"] == "IN"
    # Without the values OpenJD refuses to make the job; with the printed command it runs it all.
    bare = subprocess.run([str(OPENJD), "run", str(template), "--step", "Summary", "--run-dependencies"], capture_output=True, text=True, timeout=120)
    assert bare.returncode != 0 and "Values missing for required job parameters" in bare.stdout + bare.stderr
    done = subprocess.run(_printed_command(result.stdout), capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert done.returncode == 0 and "Session ended successfully" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    summary = json.loads((results / "summary.json").read_text())
    assert summary["shards"] == 2 and summary["succeeded"] == 3 and summary["failed"] == 0
    for name in ("walk", "cmu_cgspeed_09_03_run", "07_01_cmu"):
        assert (results / name / f"{name}.glb").is_file()
    assert not (job / "out").exists()


def test_an_openjd_bundle_with_results_inside_it_runs_with_its_defaults(tmp_path: Path) -> None:
    job = tmp_path / "job"
    inside = job / "takes"
    inside.mkdir(parents=True)
    (inside / "walk.bvh").write_bytes(INPUTS[0].read_bytes())
    result = run_cli("farm", "openjd", inside, "-o", job, "--tasks", "1", "--no-cache", "--set", 'pipeline.stages=["import","export"]')
    assert result.returncode == 0, result.stderr
    command = _printed_command(result.stdout)
    assert "-p" not in command  # every path lies in the bundle: defaults relative to the template
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert json.loads((job / "out" / "summary.json").read_text())["succeeded"] == 1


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
