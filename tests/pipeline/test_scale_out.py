"""Scale-out: shards that cover every input once, and a real Dask cluster (a scheduler and two
workers as separate processes) that finishes a batch with the same outputs when a worker is killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mocap.pipeline.batch import assign_labels, collect_inputs, shard_of

from ..conftest import DATA, MOCAP, run_cli

DASK = Path(sys.executable).with_name("dask")


def _folder(tmp_path: Path, count: int) -> Path:
    folder = tmp_path / "takes"
    folder.mkdir()
    sources = [DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh", DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh", DATA / "bvh" / "bvhtoolbox_walk01.bvh"]
    for i in range(count):
        (folder / f"take{i:02d}.bvh").write_bytes(sources[i % len(sources)].read_bytes())
    return folder


def _motion_files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.bvh"))}


def test_shards_cover_every_input_exactly_once(tmp_path: Path) -> None:
    folder = _folder(tmp_path, 12)
    out = tmp_path / "out"
    seen: list[str] = []
    for index in (1, 2, 3):
        result = run_cli("run", folder, "-o", out, "--no-cache", "--shard", f"{index}/3", "--set", 'pipeline.stages=["import","export"]')
        assert result.returncode == 0, result.stderr
        summary = json.loads((out / f"summary-shard-{index}-of-3.json").read_text())
        seen.extend(r["clip"] for r in summary["results"])
    labels = assign_labels(collect_inputs([folder]))
    assert sorted(seen) == sorted(labels) and len(seen) == len(set(seen))
    assert [shard_of(label, 3) for label in labels] == [shard_of(label, 3) for label in labels]  # stable
    assert len({shard_of(label, 3) for label in labels}) == 3  # twelve inputs fall in all three shards


def test_a_bad_shard_is_a_usage_error(tmp_path: Path) -> None:
    result = run_cli("run", DATA / "bvh", "-o", tmp_path / "out", "--shard", "4/3")
    assert result.returncode == 2 and "--shard: expected 1 <= I <= N, got '4/3'" in result.stderr


def test_a_dask_cluster_finishes_the_batch_when_a_worker_is_killed(tmp_path: Path) -> None:
    folder = _folder(tmp_path, 12)
    local = tmp_path / "local"
    assert run_cli("run", folder, "-o", local, "--no-cache").returncode == 0
    scheduler_file = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("w")
    processes = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)], stdout=log, stderr=log)]
    try:
        deadline = time.time() + 60
        while not scheduler_file.exists() and time.time() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        for _ in range(2):
            processes.append(subprocess.Popen([str(DASK), "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard"], stdout=log, stderr=log))
        out = tmp_path / "dask"
        run = subprocess.Popen([*MOCAP, "run", str(folder), "-o", str(out), "--no-cache", "--executor", "dask", "--scheduler", address], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
        deadline = time.time() + 120
        while not any(out.rglob("*.bvh")) and time.time() < deadline and run.poll() is None:
            time.sleep(0.1)
        assert run.poll() is None, "the run finished before a worker could be killed"
        processes[1].send_signal(signal.SIGKILL)  # a worker dies mid-run
        stdout, stderr = run.communicate(timeout=600)
        assert run.returncode == 0, stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["succeeded"] == 12 and summary["failed"] == 0
        assert _motion_files(out) == _motion_files(local)  # the same bytes as a local run
    finally:
        for process in processes:
            if process.poll() is None:
                process.terminate()
        for process in processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
        log.close()


@pytest.mark.parametrize("executor", ["dask"])
def test_a_local_dask_cluster_gives_the_local_outputs(executor: str, tmp_path: Path) -> None:
    folder = _folder(tmp_path, 4)
    local, other = tmp_path / "local", tmp_path / "other"
    assert run_cli("run", folder, "-o", local, "--no-cache").returncode == 0
    result = run_cli("run", folder, "-o", other, "--no-cache", "--executor", executor, "-j", "2")
    assert result.returncode == 0, result.stderr
    assert _motion_files(other) == _motion_files(local)
