"""Shared cache and outputs under stress: two runs at once on the same folder and cache, and runs
killed with SIGKILL at random moments and run again, leave no corrupt cache entry and no
half-written output, and end byte-identical to an undisturbed run."""

from __future__ import annotations

import random
import signal
import subprocess
import time
from pathlib import Path

from mocap.pipeline.bundle import read_bundle

from ..conftest import DATA, MOCAP, run_cli

SOURCES = [DATA / "bvh" / "cmu_cgspeed_02_01_walk.bvh", DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh", DATA / "bvh" / "bvhtoolbox_walk01.bvh"]


def _folder(tmp_path: Path, count: int) -> Path:
    folder = tmp_path / "takes"
    folder.mkdir()
    for i in range(count):
        (folder / f"take{i:02d}.bvh").write_bytes(SOURCES[i % len(SOURCES)].read_bytes())
    return folder


def _outputs(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file() and p.suffix in (".bvh", ".glb")}


def _cache_is_sound(cache: Path) -> int:
    """Every cache entry reads back whole (digests checked); returns how many there are. (A killed
    writer may leave a ``.<name>.*.tmp`` beside them: never read as an entry, removed by gc.)"""
    entries = [p for p in cache.rglob("*.mcb") if p.is_file()]
    for entry in entries:
        read_bundle(entry)  # raises DamagedBundle on a torn or mixed entry
    strays = [p for p in cache.rglob("*") if p.is_file() and p.suffix not in (".mcb", ".json")]  # (.json: file digests)
    assert all(p.name.startswith(".") and p.name.endswith(".tmp") for p in strays), strays
    return len(entries)


ARGS = ["--set", 'stages.export.formats=["bvh","glb"]']


def test_two_runs_at_once_and_killed_runs_end_like_an_undisturbed_one(tmp_path: Path) -> None:
    folder = _folder(tmp_path, 9)
    reference = tmp_path / "reference"
    assert run_cli("run", folder, "-o", reference, "--no-cache", *ARGS).returncode == 0
    out, cache = tmp_path / "out", tmp_path / "cache"
    command = [*MOCAP, "run", str(folder), "-o", str(out), "--cache-dir", str(cache), "-j", "2", *ARGS]
    # Two runs at once on the same folder, cache and output folder.
    both = [subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for _ in range(2)]
    for process in both:
        assert process.wait(timeout=900) == 0, process.stderr.read().decode()[-2000:]
    assert _outputs(out) == _outputs(reference)
    _cache_is_sound(cache)
    # Killed at random moments, then run again: the finished run is the undisturbed one.
    killed_out, killed_cache = tmp_path / "killed", tmp_path / "killed-cache"
    command = [*MOCAP, "run", str(folder), "-o", str(killed_out), "--cache-dir", str(killed_cache), "-j", "2", *ARGS]
    rng = random.Random(7)
    for _ in range(4):
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(rng.uniform(0.5, 3.0))
        if process.poll() is None:
            subprocess.run(["pkill", "-KILL", "-s", str(process.pid)], check=False)  # the run and its workers
            process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        _cache_is_sound(killed_cache)
        for name, data in _outputs(killed_out).items():  # whatever is there is whole
            assert data == (reference / name).read_bytes(), name
    assert subprocess.run(command, capture_output=True, timeout=900).returncode == 0
    assert _outputs(killed_out) == _outputs(reference)
    assert _cache_is_sound(killed_cache) > 0
