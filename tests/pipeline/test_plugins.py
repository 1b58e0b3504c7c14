"""Plug-ins from another installed distribution: a real package, built and installed with pip,
adds a stage and a format through entry points, and the pipeline runs them."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ..conftest import BVH_DIR, run_cli

PLUGIN = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "mocap-plugin-example"
        version = "1.0"

        [project.entry-points."mocap.stages"]
        mirror = "mocap_plugin_example:Mirror"
        buggy = "mocap_plugin_example:Buggy"

        [project.entry-points."mocap.converters"]
        csv = "mocap_plugin_example:CSV"

        [tool.setuptools]
        py-modules = ["mocap_plugin_example"]
    """,
    "mocap_plugin_example.py": """
        from dataclasses import dataclass
        from pathlib import Path

        import numpy as np

        from mocap.pipeline import Format, Stage, world_positions


        class Mirror(Stage):
            '''Mirror the clip left to right (x -> -x) by flipping its root path.'''

            name = "mirror"
            version = "1"
            consumes = ("source",)
            produces = ("source",)

            @dataclass(frozen=True, kw_only=True)
            class Config:
                scale: float = -1.0

            def run(self, inputs, config, context):
                motion = inputs["source"]
                root = np.array(motion.root_translation_m)
                root[:, 0] *= config.scale
                context.warn(f"mirrored with scale {config.scale}")
                return {"source": motion.replace(root_translation_m=root)}


        class Buggy(Stage):
            '''A stage with a bug: it divides by zero.'''

            name = "buggy"
            version = "1"
            consumes = ("source",)
            produces = ("source",)

            @dataclass(frozen=True, kw_only=True)
            class Config:
                pass

            def run(self, inputs, config, context):
                return {"source": inputs["source"].num_frames / 0}


        def write_csv(motion, path, options, warn):
            pos = world_positions(motion)
            Path(path).write_text("\\n".join(",".join(f"{v:.6f}" for v in frame.ravel()) for frame in pos))
            return [Path(path)]


        CSV = Format(name="csv", extensions=(".csv",), description="world positions as CSV", write=write_csv)
    """,
}


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("plugin")
    source = root / "src"
    source.mkdir()
    for name, text in PLUGIN.items():
        (source / name).write_text(textwrap.dedent(text))
    site = root / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target", str(site), str(source)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    assert list(site.glob("mocap_plugin_example-1.0.dist-info/entry_points.txt"))
    return site


def test_plugin_stage_and_format_are_listed(plugin_site: Path) -> None:
    result = run_cli("plugins", "--json", env={"PYTHONPATH": str(plugin_site)})
    assert result.returncode == 0, result.stderr
    listing = json.loads(result.stdout)
    assert listing["stages"]["mirror"]["module"] == "mocap_plugin_example"
    assert listing["formats"]["csv"] == {
        "extensions": [".csv"], "read": False, "write": True, "available": True, "missing": [], "description": "world positions as CSV"
    }
    assert {"import", "export"} <= set(listing["stages"])


def test_pipeline_runs_the_plugin_stage_and_writer(plugin_site: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_cli(
        "run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", out, "--no-cache",
        "--set", 'pipeline.stages=["import","mirror","export"]',
        "--set", 'stages.export.formats=["bvh","csv"]',
        "--set", "stages.mirror.scale=-1.0",
        env={"PYTHONPATH": str(plugin_site)},
    )
    assert result.returncode == 0, result.stderr
    clip = out / "cmu_cgspeed_09_03_run"
    rows = (clip / "cmu_cgspeed_09_03_run.csv").read_text().splitlines()
    assert len(rows) == 129
    plain = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", tmp_path / "plain", "--no-cache",
                    "--set", 'stages.export.formats=["bvh"]', "--set", 'pipeline.stages=["import","export"]')
    assert plain.returncode == 0
    from mocap.converters.bvh import read_bvh

    (mirrored,) = read_bvh(clip / "cmu_cgspeed_09_03_run.bvh")
    (original,) = read_bvh(tmp_path / "plain" / "cmu_cgspeed_09_03_run" / "cmu_cgspeed_09_03_run.bvh")
    assert abs(mirrored.root_translation_m[:, 0] + original.root_translation_m[:, 0]).max() < 1e-6
    assert abs(original.root_translation_m[:, 0]).max() > 0.01
    report = json.loads((clip / "report.json").read_text())
    assert [s["name"] for s in report["stages"]] == ["import", "mirror", "export"]
    assert "mirrored with scale -1.0" in report["warnings"]


def test_plugin_config_is_validated_like_built_ins(plugin_site: Path, tmp_path: Path) -> None:
    result = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", tmp_path, "--set", 'pipeline.stages=["import","mirror","export"]',
                     "--set", "stages.mirror.scael=2", env={"PYTHONPATH": str(plugin_site)})
    assert result.returncode == 2
    assert "stages.mirror: unknown key 'scael'. Valid keys: ['scale']" in result.stderr


def test_a_bug_in_a_stage_fails_the_clip_as_an_internal_error_with_exit_4(plugin_site: Path, tmp_path: Path) -> None:
    result = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", BVH_DIR / "bvhtoolbox_walk01.bvh", "-o", tmp_path / "out", "--no-cache",
                     "--set", 'pipeline.stages=["import","buggy","export"]', env={"PYTHONPATH": str(plugin_site)})
    assert result.returncode == 4, result.stderr  # a bug: not worth a farm's retry, not the input's fault
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert {(f["stage"], f["kind"]) for f in summary["failures"]} == {("buggy", "internal")}
    assert all(f["reason"] == "internal error: ZeroDivisionError: division by zero" for f in summary["failures"])
    assert "Traceback" not in result.stderr


def test_two_plugins_registering_one_stage_name_is_an_error_naming_both(tmp_path: Path) -> None:
    site = tmp_path / "site"
    info = site / "shadowing_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: shadowing-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mocap.stages]\nmap = shadowing_plugin:Map\n")
    result = run_cli("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "two plug-ins register the stage 'map'" in result.stderr
    assert "shadowing-plugin" in result.stderr and "mocap-pipeline" in result.stderr


def test_broken_plugin_is_reported_with_its_distribution(tmp_path: Path) -> None:
    site = tmp_path / "site"
    info = site / "broken_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mocap.stages]\nghost = no_such_module:Ghost\n")
    result = run_cli("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode == 2
    assert "entry point 'ghost' = 'no_such_module:Ghost' of broken-plugin failed to load: ModuleNotFoundError" in result.stderr
    assert "Traceback" not in result.stderr
