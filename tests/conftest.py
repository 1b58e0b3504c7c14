"""Shared fixtures: the real data files in ../shared/data (read from there, never copied)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
BVH_DIR = DATA / "bvh"
BVH_FILES = sorted(BVH_DIR.glob("*.bvh"))
MOCAP = [sys.executable, "-m", "mocap.pipeline.cli"]

if not BVH_FILES:  # the suite is meaningless without the corpus: fail, never skip
    raise RuntimeError(f"no BVH files found in {BVH_DIR}; the tests read ../shared/data beside the repository")


def run_cli(*args: str | os.PathLike[str], env: dict[str, str] | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run the mocap CLI in a subprocess (stdout not a terminal), capturing output."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([*MOCAP, *map(str, args)], capture_output=True, text=True, env=full_env, cwd=cwd, timeout=600)


@pytest.fixture
def cache_dir(tmp_path: Path) -> Path:
    return tmp_path / "cache"


WALK = REPO / "configs" / "motions" / "walk.bvh"
CMU_WALK = BVH_DIR / "cmu_cgspeed_02_01_walk.bvh"


@pytest.fixture(scope="session")
def preview_batch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``mocap run --preview`` on the demo walk, a CMU walk and a truncated BVH (which fails): the
    output folder, with its previews, report.html pages and index.html."""
    root = tmp_path_factory.mktemp("preview_batch")
    broken = root / "inputs" / "truncated_take.bvh"
    broken.parent.mkdir()
    broken.write_bytes(CMU_WALK.read_bytes()[:700])
    out = root / "out"
    done = run_cli("run", WALK, CMU_WALK, broken, "-o", out, "--no-cache", "-j", "2", "--preview")
    assert done.returncode == 1, done.stderr  # one input failed, the others are done
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["succeeded"], summary["failed"]) == (2, 1), summary["failures"]
    return out
