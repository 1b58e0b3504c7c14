"""The content-addressed cache: reruns load every stage, an export change reruns only export,
damaged entries are rebuilt, writes are atomic, gc trims by size."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from mocap.pipeline.batch import collect_inputs, run_batch
from mocap.pipeline.cache import Cache
from mocap.pipeline.config import load_settings

from ..conftest import BVH_DIR, run_cli

FILES = [BVH_DIR / "cmu_cgspeed_09_03_run.bvh", BVH_DIR / "bvhtoolbox_walk01.bvh"]


def stage_flags(summary: dict) -> dict[str, list[str]]:
    return {r["clip"]: r["cached_stages"] for r in summary["results"]}


def test_second_run_loads_every_stage_and_writes_identical_outputs(tmp_path: Path, cache_dir: Path) -> None:
    out = tmp_path / "out"
    first = run_cli("run", *FILES, "-o", out, "--cache-dir", cache_dir)
    assert first.returncode == 0, first.stderr
    one = json.loads((out / "summary.json").read_text())
    assert one["stage_runs"] == {"cached": 0, "computed": 8}  # import, map, track, export, two clips
    written = {p: p.read_bytes() for p in out.glob("*/*.bvh")}
    second = run_cli("run", *FILES, "-o", out, "--cache-dir", cache_dir)
    assert second.returncode == 0
    two = json.loads((out / "summary.json").read_text())
    assert two["stage_runs"] == {"cached": 8, "computed": 0}
    every = ["import", "map", "track", "export"]
    assert stage_flags(two) == {"cmu_cgspeed_09_03_run": every, "bvhtoolbox_walk01": every}
    assert {p: p.read_bytes() for p in out.glob("*/*.bvh")} == written


def test_changing_an_export_option_reruns_only_export(tmp_path: Path, cache_dir: Path) -> None:
    out = tmp_path / "out"
    assert run_cli("run", *FILES, "-o", out, "--cache-dir", cache_dir).returncode == 0
    result = run_cli("run", *FILES, "-o", out, "--cache-dir", cache_dir, "--set", "stages.export.units=m")
    assert result.returncode == 0
    summary = json.loads((out / "summary.json").read_text())
    before_export = ["import", "map", "track"]
    assert stage_flags(summary) == {"cmu_cgspeed_09_03_run": before_export, "bvhtoolbox_walk01": before_export}
    assert "OFFSET 0 1.049637 0" in (out / "bvhtoolbox_walk01" / "bvhtoolbox_walk01.bvh").read_text()  # the rig's hips, in m


def test_damaged_entry_is_a_miss_and_is_rebuilt(tmp_path: Path, cache_dir: Path) -> None:
    settings = load_settings()
    cache = Cache(cache_dir)
    inputs = collect_inputs([FILES[0]])
    run_batch(inputs, settings, cache, tmp_path / "a")
    entries = sorted(cache_dir.glob("*/*.mcb"))
    assert len(entries) == 4
    for entry in entries:  # cut every entry in half
        data = entry.read_bytes()
        entry.write_bytes(data[: len(data) // 2])
    batch = run_batch(inputs, settings, Cache(cache_dir), tmp_path / "b")
    assert batch.clips[0].status == "ok"
    assert [s.cached for s in batch.clips[0].stages] == [False] * 4
    assert (tmp_path / "b" / "cmu_cgspeed_09_03_run" / "cmu_cgspeed_09_03_run.bvh").read_bytes() == \
        (tmp_path / "a" / "cmu_cgspeed_09_03_run" / "cmu_cgspeed_09_03_run.bvh").read_bytes()
    again = run_batch(inputs, settings, Cache(cache_dir), tmp_path / "c")
    assert [s.cached for s in again.clips[0].stages] == [True] * 4


def test_no_temporary_files_are_left_behind(tmp_path: Path, cache_dir: Path) -> None:
    run_batch(collect_inputs(FILES), load_settings(), Cache(cache_dir), tmp_path / "out")
    leftovers = [p for p in [*cache_dir.rglob("*"), *(tmp_path / "out").rglob("*")] if p.name.endswith(".tmp")]
    assert leftovers == []


def test_cache_info_clear_and_gc(tmp_path: Path, cache_dir: Path) -> None:
    assert run_cli("run", *FILES, "-o", tmp_path / "out", "--cache-dir", cache_dir).returncode == 0
    info = run_cli("cache", "info", "--cache-dir", cache_dir)
    assert info.returncode == 0 and "8 entries" in info.stdout
    entries = sorted(cache_dir.glob("*/*.mcb"), key=lambda p: p.stat().st_size)
    for i, entry in enumerate(entries):  # make them old, the largest the least recently used
        os.utime(entry, (1000.0 + i, 1000.0 + (len(entries) - i)))
    total = sum(p.stat().st_size for p in entries)
    keep = total - entries[-1].stat().st_size
    gc = run_cli("cache", "gc", "--max-size", str(keep), "--cache-dir", cache_dir)
    assert gc.returncode == 0 and "removed 1 entries" in gc.stdout
    assert not entries[-1].exists() and all(p.exists() for p in entries[:-1])
    cleared = run_cli("cache", "clear", "--cache-dir", cache_dir)
    assert "removed 7 entries" in cleared.stdout and list(cache_dir.glob("*/*.mcb")) == []
    bad = run_cli("cache", "gc", "--max-size", "lots", "--cache-dir", cache_dir)
    assert bad.returncode == 2 and "expected a size such as 500M" in bad.stderr


@pytest.mark.parametrize("jobs", ["2"])
def test_parallel_batch_gives_the_same_outputs(tmp_path: Path, cache_dir: Path, jobs: str) -> None:
    serial = run_cli("run", *FILES, "-o", tmp_path / "serial", "--no-cache")
    parallel = run_cli("run", *FILES, "-o", tmp_path / "parallel", "-j", jobs, "--cache-dir", cache_dir)
    assert serial.returncode == parallel.returncode == 0
    for f in FILES:
        a = (tmp_path / "serial" / f.stem / f"{f.stem}.bvh").read_bytes()
        b = (tmp_path / "parallel" / f.stem / f"{f.stem}.bvh").read_bytes()
        assert a == b


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_outputs_and_cache_entries_get_the_umask_permissions(tmp_path: Path, umask: int) -> None:
    """Written through temporary files, outputs must still get open()'s permissions (0666 less
    the umask), not mkstemp's 0600 that would hide them from the rest of a farm or studio."""
    import subprocess
    import sys

    cache, out = tmp_path / "cache", tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "mocap.pipeline.cli", "run", FILES[1], "-o", out, "--cache-dir", cache,
                           "--set", 'pipeline.stages=["import","map","export"]'],
                          capture_output=True, text=True, timeout=600, preexec_fn=lambda: os.umask(umask))
    assert done.returncode == 0, done.stderr
    written = [p for p in [*out.rglob("*"), *cache.rglob("*")] if p.is_file()]
    assert len(written) >= 5  # a BVH, report.json, summary.json and the cache's entries
    assert {oct(p.stat().st_mode & 0o777) for p in written} == {oct(0o666 & ~umask)}


def test_bundle_metadata_reads_the_first_member_and_still_refuses_damaged_files(tmp_path: Path) -> None:
    """read_bundle_meta takes the index from the file's first member, but only when the zip's end
    record closes the file; a cut file is damaged, and a zip laid out otherwise is read as a zip."""
    import zipfile

    import numpy as np

    from mocap.pipeline.bundle import Bundle, DamagedBundle, read_bundle, read_bundle_meta, write_bundle

    path = tmp_path / "entry.mcb"
    write_bundle(Bundle(kind="artifacts", meta={"answer": 42}, arrays={"a": np.arange(1000.0)}), path)
    assert read_bundle_meta(path) == ("artifacts", {"answer": 42})
    data = path.read_bytes()
    for cut in (len(data) - 1, len(data) // 2, 200):
        (tmp_path / "cut.mcb").write_bytes(data[:cut])
        with pytest.raises(DamagedBundle):
            read_bundle_meta(tmp_path / "cut.mcb")
    # The same members with the index last: not the fast layout, read through zipfile.
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(tmp_path / "other.mcb", "w") as target:
        for name in reversed(source.namelist()):
            target.writestr(name, source.read(name))
    assert read_bundle_meta(tmp_path / "other.mcb") == ("artifacts", {"answer": 42})
    assert np.array_equal(read_bundle(tmp_path / "other.mcb").arrays["a"], np.arange(1000.0))


# Files a setting names enter the key by their content: an edit recomputes the stages that read
# them (and those after), an unchanged rerun is all cache hits.

WALK_FILE = BVH_DIR / "bvhtoolbox_walk01.bvh"
PACKAGED = Path(__file__).resolve().parents[2] / "configs"


def _cached(out: Path, cache_dir: Path, *settings: str) -> list[str]:
    result = run_cli("run", WALK_FILE, "-o", out, "--cache-dir", cache_dir, *(a for s in settings for a in ("--set", s)))
    assert result.returncode == 0, result.stderr
    return stage_flags(json.loads((out / "summary.json").read_text()))["bvhtoolbox_walk01"]


def test_an_edited_rig_file_recomputes_every_stage_that_reads_it(tmp_path: Path, cache_dir: Path) -> None:
    rig = tmp_path / "myrig.toml"
    rig.write_text((PACKAGED / "rig" / "paper18.toml").read_text())
    settings = (f'stages.map.rig="{rig}"', f'stages.track.rig="{rig}"')
    out = tmp_path / "out"
    assert _cached(out, cache_dir, *settings) == []
    first = (out / "bvhtoolbox_walk01" / "bvhtoolbox_walk01.bvh").read_bytes()
    assert _cached(out, cache_dir, *settings) == ["import", "map", "track", "export"]
    text = rig.read_text()
    assert "mass_kg = 15.0" in text  # the torso's, Table I
    rig.write_text(text.replace("mass_kg = 15.0", "mass_kg = 20.0", 1))
    assert _cached(out, cache_dir, *settings) == ["import"]
    assert (out / "bvhtoolbox_walk01" / "bvhtoolbox_walk01.bvh").read_bytes() != first  # a heavier torso moves otherwise
    assert _cached(out, cache_dir, *settings) == ["import", "map", "track", "export"]


def test_an_edited_rig_base_preset_is_part_of_the_key(tmp_path: Path) -> None:
    from mocap.pipeline.rig import rig_assets

    rig = tmp_path / "light.toml"
    rig.write_text('base = "paper18"\n[bones.torso]\nmass_kg = 12.0\n')
    assets = rig_assets(str(rig), "stages.track.rig")
    assert set(assets) == {"stages.track.rig", "stages.track.rig.base"}
    assert Path(str(assets["stages.track.rig.base"])).name == "paper18.toml"


def test_an_edited_mapping_file_recomputes_map_and_after(tmp_path: Path, cache_dir: Path) -> None:
    mapping = tmp_path / "walk.toml"
    out = tmp_path / "out"
    saved = run_cli("inspect", WALK_FILE, "--save-mapping", mapping)
    assert saved.returncode == 0, saved.stderr
    setting = f'stages.map.mapping_file="{mapping}"'
    assert _cached(out, cache_dir, setting) == []
    assert _cached(out, cache_dir, setting) == ["import", "map", "track", "export"]
    mapping.write_text(mapping.read_text() + "\n# edited: the same mapping, other bytes\n")
    assert _cached(out, cache_dir, setting) == ["import"]
    assert _cached(out, cache_dir, setting) == ["import", "map", "track", "export"]


def test_an_edited_falling_reference_recomputes_track_and_after(tmp_path: Path, cache_dir: Path) -> None:
    falls = tmp_path / "falls"
    falls.mkdir()
    for direction in ("front", "back", "left", "right"):
        (falls / f"fall_{direction}.bvh").write_bytes((PACKAGED / "motions" / f"fall_{direction}.bvh").read_bytes())
    setting = f'stages.track.falls="{falls}"'
    out = tmp_path / "out"
    assert _cached(out, cache_dir, setting) == []
    assert _cached(out, cache_dir, setting) == ["import", "map", "track", "export"]
    fall = falls / "fall_left.bvh"
    fall.write_bytes(fall.read_bytes() + b"\n")
    assert _cached(out, cache_dir, setting) == ["import", "map"]
    assert _cached(out, cache_dir, setting) == ["import", "map", "track", "export"]


@pytest.mark.parametrize("setting", ["stages.track.rig", "stages.map.mapping_file", "stages.track.falls"])
def test_a_file_a_setting_names_that_is_not_there_is_a_config_error_before_any_work(setting: str, tmp_path: Path) -> None:
    missing = tmp_path / ("gone" if setting.endswith("falls") else "gone.toml")
    result = run_cli("run", WALK_FILE, "-o", tmp_path / "out", "--no-cache", "--set", f'{setting}="{missing}"')
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert str(missing) in result.stderr and not (tmp_path / "out").exists()
