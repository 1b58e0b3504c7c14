"""Config layering and validation: unknown keys list the valid ones; --set uses TOML values."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mocap.pipeline import ConfigError
from mocap.pipeline.config import load_settings, parse_override

from ..conftest import BVH_DIR, run_cli


def test_defaults_run_the_whole_method() -> None:
    settings = load_settings()
    assert settings.pipeline.stages == ("import", "map", "track", "export")
    assert settings.config_of("export").formats == ("bvh",)
    assert settings.config_of("export").skeleton == "rig"


def test_user_file_states_only_what_it_changes(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text('[stages.export]\nunits = "cm"\n')
    settings = load_settings([user])
    assert settings.config_of("export").units == "cm"
    assert settings.config_of("export").formats == ("bvh",)  # untouched default
    assert settings.config_of("import").units == "auto"


def test_set_overrides_apply_last_with_toml_values(tmp_path: Path) -> None:
    user = tmp_path / "user.toml"
    user.write_text('[stages.import]\nunits = "cm"\n')
    settings = load_settings([user], ["stages.import.units=0.0254", "pipeline.seed=7", 'stages.export.formats=["bvh"]'])
    assert settings.config_of("import").units == 0.0254
    assert settings.pipeline.seed == 7
    assert parse_override("stages.export.skeleton=source") == (["stages", "export", "skeleton"], "source")
    assert parse_override('a.b="x y"') == (["a", "b"], "x y")


@pytest.mark.parametrize(
    "override,message",
    [
        ("stages.export.formatz=1", "stages.export: unknown key 'formatz'. Valid keys: ['formats', 'hands', 'root_motion', 'skeleton', 'target', 'units', 'up_axis']"),
        ("stages.export.skeleton=bones", "stages.export.skeleton: expected 'rig' or 'source' or 'target', got 'bones'"),
        ("stages.import.up_axis=x", "stages.import.up_axis: expected 'auto' or 'y' or 'z', got 'x'"),
        ('stages.export.formats=["obj"]', "stages.export.formats: Invalid format 'obj'. Available formats: ['bvh', 'fbx', 'glb', 'gltf', 'usd', 'usda', 'usdc']"),
        ("pipeline.seed=1.5", "pipeline.seed: expected an integer, got 1.5"),
        ("colour=1", "config: unknown table 'colour'"),
        ("stages.export.formats=[]", "expected at least one format"),
    ],
)
def test_invalid_settings_say_what_is_expected(override: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings([], [override])
    assert message in str(info.value)


def test_stage_not_installed_names_the_available_ones() -> None:
    with pytest.raises(ConfigError, match=r"Invalid stage 'smooth': not installed. Available stages: \['export', 'import', 'map', 'preview', 'track'\]"):
        load_settings([], ['pipeline.stages=["import", "smooth", "track", "export"]'])


def test_cli_config_errors_exit_2_with_one_line(tmp_path: Path) -> None:
    result = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", tmp_path / "out", "--set", 'pipeline.stages=["import","smooth","export"]')
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert "Invalid stage 'smooth': not installed. Available stages: ['export', 'import', 'map', 'preview', 'track']" in result.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[stages.export\n")
    result = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", tmp_path / "out", "-c", bad)
    assert result.returncode == 2 and f"{bad}: invalid TOML" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        # preview adds its images to the files export makes; before export, export's files replace them
        (["import", "track", "preview", "export"],
         "pipeline.stages: 'preview' reads 'files', which 'export' produces, but 'export' comes after it in "
         "['import', 'track', 'preview', 'export']; put 'export' before 'preview': ['import', 'track', 'export', 'preview']"),
        # track would simulate the source skeleton, which is not the rig
        (["import", "track", "map", "export"],
         "'track' reads 'rig', which 'map' produces, but 'map' comes after it in ['import', 'track', 'map', 'export']; "
         "put 'map' before 'track': ['import', 'map', 'track', 'export']"),
        (["map", "export"], "pipeline.stages: stage 'map' reads one of ['source'], which no stage before it produces"),
    ],
)
def test_a_stage_order_that_would_lose_work_is_refused_before_any(stages: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings([], [f"pipeline.stages={json.dumps(stages)}"])
    assert message in str(info.value)


@pytest.mark.parametrize("stages", [["import", "map", "track", "export", "preview"], ["import", "track", "export"], ["import", "export"],
                                    ["import", "map", "export"], ["import", "track", "export", "preview"]])
def test_orders_that_work_are_accepted(stages: list[str]) -> None:
    assert load_settings([], [f"pipeline.stages={json.dumps(stages)}"]).pipeline.stages == tuple(stages)


def test_the_cli_refuses_a_lossy_order_with_exit_2_and_writes_nothing(tmp_path: Path) -> None:
    result = run_cli("run", BVH_DIR / "cmu_cgspeed_09_03_run.bvh", "-o", tmp_path / "out", "--set", 'pipeline.stages=["import","track","preview","export"]')
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "put 'export' before 'preview'" in result.stderr and not (tmp_path / "out").exists()
