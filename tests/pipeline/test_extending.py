"""A newcomer's path to a new stage and a new format, followed as written: the plug-ins in
``stages/README.md`` ("How to add a stage") and ``converters/README.md`` ("How to add a format")
are built from those files' own code blocks, installed with pip, and run by the pipeline."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import forward_kinematics

from ..conftest import REPO, WALK, run_cli


def plugin_files(readme: Path, section: str) -> dict[str, str]:
    """The files of the section's example: each code block under a line naming its file in backquotes."""
    text = readme.read_text()
    start = text.index(f"## {section}")
    end = text.find("\n## ", start + 1)
    body = text[start : end if end > 0 else len(text)]
    files = dict(re.findall(r"^`([\w.]+)`:\n\n```\w*\n(.*?)^```", body, flags=re.M | re.S))
    assert "pyproject.toml" in files and len(files) == 2, f"{readme}: expected a pyproject.toml and a module in {section!r}, got {list(files)}"
    return files


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("newcomer")
    target = root / "site"
    for folder, readme, section in (("stage", REPO / "stages" / "README.md", "How to add a stage"),
                                    ("format", REPO / "converters" / "README.md", "How to add a format")):
        source = root / folder
        source.mkdir()
        for name, text in plugin_files(readme, section).items():
            (source / name).write_text(text)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target", str(target), str(source)],
                       check=True, capture_output=True, timeout=300)
    return target


def test_the_documented_stage_and_format_are_installed(site: Path) -> None:
    listing = json.loads(run_cli("plugins", "--json", env={"PYTHONPATH": str(site)}).stdout)
    assert listing["stages"]["trim"]["module"] == "mocap_trim"
    assert listing["formats"]["mjson"]["read"] and listing["formats"]["mjson"]["write"]


def test_the_documented_stage_trims_and_the_format_reads_back_what_it_wrote(site: Path, tmp_path: Path) -> None:
    env = {"PYTHONPATH": str(site)}
    done = run_cli("run", WALK, "-o", tmp_path / "trimmed", "--no-cache", "--set", 'pipeline.stages=["import", "trim", "export"]',
                   "--set", "stages.trim.start_s=1.0", "--set", "stages.trim.end_s=3.0", "--set", 'stages.export.formats=["bvh", "mjson"]', env=env)
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "trimmed" / "walk" / "report.json").read_text())
    assert "trim: kept frames 50 to 150" in report["warnings"]
    assert report["trim"] == {"kept_s": 2.0, "first_frame": 50}
    # The plug-in's headline figure on every page, through the reporting contract alone.
    (result,) = json.loads((tmp_path / "trimmed" / "summary.json").read_text())["results"]
    assert result["metrics"]["kept_s"] == 2.0
    index = (tmp_path / "trimmed" / "index.html").read_text()
    assert '<th class="num">kept (s)</th>' in index and '<td class="num" data-sort="2.0">2.0</td>' in index
    assert "<tr><th>trimmed to</th><td>2.00 s from frame 50</td></tr>" in (tmp_path / "trimmed" / "walk" / "report.html").read_text()
    assert "kept 2.00 s" in done.stdout  # the clip's line in the log
    (trimmed,) = read_bvh(tmp_path / "trimmed" / "walk" / "walk.bvh")
    assert trimmed.num_frames == 101  # 1 s to 3 s at 50 fps
    again = run_cli("run", tmp_path / "trimmed" / "walk" / "walk.mjson", "-o", tmp_path / "again", "--no-cache",
                    "--set", 'pipeline.stages=["import", "export"]', "--set", 'stages.export.formats=["bvh"]', "--set", 'stages.export.units="m"', env=env)
    assert again.returncode == 0, again.stderr
    (back,) = read_bvh(tmp_path / "again" / "walk" / "walk.bvh")
    np.testing.assert_allclose(forward_kinematics(back)[0], forward_kinematics(trimmed)[0], atol=1e-6)
    bad = tmp_path / "broken.mjson"
    bad.write_text('{"names": ["hip"]}')
    refused = run_cli("inspect", bad, env=env)
    assert refused.returncode != 0 and "broken.mjson" in refused.stderr and "not a motion as mjson" in refused.stderr and "Traceback" not in refused.stderr
