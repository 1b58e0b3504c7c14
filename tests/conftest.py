"""Shared fixtures: the real data files in ../shared/data (read from there, never copied)."""

from __future__ import annotations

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
