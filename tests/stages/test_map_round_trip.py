"""mocap's own output maps back: every humanoid of the corpus, written on its own skeleton
(``skeleton = "source"``) in every format mocap reads, is read back and maps with the same bones.

CesiumMan's BVH used to be the exception: a BVH's zero pose is the skeleton's offsets, and
CesiumMan's is its Z-up bind pose, no standing body; the map now reads the body from the motion.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mocap.pipeline import StageContext
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.registry import reader_for
from mocap.stages.map import MapConfig, MapStage

from ..conftest import BVH_FILES, DATA, run_cli

HUMANOIDS = [
    *BVH_FILES,
    *sorted((DATA / "bvh_iclone").glob("*.bvh")),
    DATA / "fbx" / "07_01_cmu.fbx",
    DATA / "fbx" / "09_11_cmu.fbx",
    DATA / "fbx" / "maya_human_ik_6100_ascii.fbx",
    DATA / "fbx" / "maya_kenney_character_7700_binary.fbx",
    DATA / "gltf" / "CesiumMan.glb",
    DATA / "gltf" / "RiggedFigure.glb",
]
FORMATS = {"bvh": ".bvh", "fbx": ".fbx", "glb": ".glb"}


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("own_output") / "out"
    result = run_cli("run", *HUMANOIDS, "-o", out, "--no-cache", "-j", "2", "--set", 'pipeline.stages=["import","map","export"]',
                     "--set", "stages.export.skeleton=source", "--set", f"stages.export.formats={json.dumps(list(FORMATS))}")
    assert result.returncode == 0, result.stderr[-3000:]
    return out


def _mapped(path: Path) -> dict[str, list[str]]:
    (clip,) = reader_for(path)(path, ReadOptions(), lambda _: None)
    out = MapStage().run({"source": clip}, MapConfig(), StageContext(clip=clip.name, input_path=path, warn=lambda _: None))
    return dict(out["mapping"].data["mapped"])


@pytest.mark.parametrize("path", HUMANOIDS, ids=lambda p: p.name)
def test_the_source_skeleton_written_in_every_format_maps_again(written: Path, path: Path) -> None:
    folder = written / path.stem
    original = json.loads((folder / "report.json").read_text())["mapping"]["mapped"]
    for fmt, suffix in FORMATS.items():
        files = sorted(folder.glob(f"*{suffix}"))
        assert len(files) == 1, (fmt, [p.name for p in folder.iterdir()])
        assert _mapped(files[0]) == original, (path.name, fmt)
