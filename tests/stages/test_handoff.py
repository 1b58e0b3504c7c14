"""The map stage hands the export stage a typed ``clip_mapping``, not its report: it survives the
cache exactly, the export reads it, and one made for another skeleton is refused by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.converters.bvh import read_bvh
from mocap.pipeline import StageContext
from mocap.pipeline.artifacts import Report, decode_artifacts, encode_artifacts
from mocap.pipeline.errors import MocapError, StageError
from mocap.pipeline.kinematics import world_positions
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import load_rig
from mocap.stages.exporter import ExportConfig, ExportStage
from mocap.stages.handoffs import CLIP_MAPPING, ClipMapping
from mocap.stages.map import MapConfig, MapStage, to_source

from ..conftest import CMU_WALK, DATA

#: SOURCES.md: the cgspeed conversions start with one T-pose frame, which the map drops.
ICLONE_WALK = DATA / "bvh_iclone" / "cmu_iclone_002_01_walk.bvh"


def _map(motion: Motion, **settings: object) -> dict[str, object]:
    context = StageContext(clip=motion.name, input_path=Path(motion.name), warn=lambda _: None)
    return dict(MapStage().run({"source": motion}, MapConfig(**settings), context))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def walk() -> tuple[Motion, dict[str, object]]:
    source = read_bvh(CMU_WALK)[0]
    return source, _map(source)


def test_the_map_stage_hands_over_what_it_decided(walk: tuple[Motion, dict[str, object]]) -> None:
    source, out = walk
    handoff = CLIP_MAPPING.of(out)
    report = out["mapping"]
    assert isinstance(report, Report)
    assert handoff.dropped_leading_frames == report.data["dropped_leading_frames"] == 1
    assert handoff.joint_names == source.skeleton.names and handoff.rig == "paper18" and not handoff.scale_to_source
    assert {b: j for b, j in handoff.mapping.named(source.skeleton).items() if j} == report.data["mapped"]
    # report.json says which frame the reference is; the arrays stay out of it
    assert report.data["reference"] == {"frame": handoff.reference.frame, "held": handoff.reference.held}


def test_the_clip_mapping_survives_the_cache_exactly(walk: tuple[Motion, dict[str, object]]) -> None:
    _, out = walk
    handoff = CLIP_MAPPING.of(out)
    back = CLIP_MAPPING.of(decode_artifacts(encode_artifacts({"clip_mapping": handoff})))
    assert back.mapping == handoff.mapping and back.joint_names == handoff.joint_names
    assert (back.dropped_leading_frames, back.rig, back.scale_to_source) == (handoff.dropped_leading_frames, handoff.rig, handoff.scale_to_source)
    a, b = handoff.reference, back.reference
    assert (a.frame, a.leg_m, a.held, sorted(a.feet)) == (b.frame, b.leg_m, b.held, sorted(b.feet))
    assert np.array_equal(a.points, b.points) and np.array_equal(a.pelvis, b.pelvis)
    assert all(np.array_equal(a.feet[s], b.feet[s]) for s in a.feet)


def test_the_export_puts_the_rig_motion_back_with_it(walk: tuple[Motion, dict[str, object]], tmp_path: Path) -> None:
    """Through the cache and the export stage, the mapped motion lands on the source skeleton as
    ``to_source`` puts it there with the stage's own mapping (frame 0, the T-pose, dropped)."""
    source, out = walk
    cached = decode_artifacts(encode_artifacts({"rig": out["rig"], "clip_mapping": out["clip_mapping"]}))
    handoff = CLIP_MAPPING.of(out)
    expected = to_source(out["rig"], source.frames(1), handoff.mapping, load_rig("paper18"), reference=handoff.reference)  # type: ignore[arg-type]
    stage = ExportStage()
    config = ExportConfig(formats=("bvh",), skeleton="source")
    assert stage.inputs_for(config, {"rig": 1, "source": 1, "clip_mapping": 1}) == ("rig", "source", "clip_mapping")
    files = stage.run({**cached, "source": source}, config, StageContext(clip="walk", input_path=CMU_WALK, warn=lambda _: None))["files"]
    (tmp_path / "walk.bvh").write_bytes(files.files["walk.bvh"])  # type: ignore[attr-defined]
    written = read_bvh(tmp_path / "walk.bvh")[0]
    assert written.num_frames == source.num_frames - 1
    assert np.abs(world_positions(written) - world_positions(expected)).max() < 1e-4  # BVH keeps 6 decimals of degrees and cm


def test_a_clip_mapping_for_another_skeleton_is_refused(walk: tuple[Motion, dict[str, object]]) -> None:
    _, out = walk
    other = read_bvh(ICLONE_WALK)[0]
    with pytest.raises(StageError, match=r"the mapping was made for a skeleton of \d+ joints .* the source has 10\d"):
        CLIP_MAPPING.of(out).for_skeleton(other.skeleton)


def test_the_export_refuses_a_report_where_the_clip_mapping_goes(walk: tuple[Motion, dict[str, object]]) -> None:
    source, out = walk
    with pytest.raises(StageError, match="artifact 'clip_mapping': expected a ClipMapping, got Report"):
        ExportStage().run({"rig": out["rig"], "source": source, "clip_mapping": out["mapping"]}, ExportConfig(formats=("bvh",), skeleton="source"),
                          StageContext(clip="walk", input_path=CMU_WALK, warn=lambda _: None))


def test_a_clip_mapping_pointing_past_its_skeleton_is_invalid(walk: tuple[Motion, dict[str, object]]) -> None:
    _, out = walk
    handoff = CLIP_MAPPING.of(out)
    with pytest.raises(MocapError, match="joint indices must be below the skeleton's 3 joints"):
        ClipMapping(mapping=handoff.mapping, joint_names=handoff.joint_names[:3], reference=handoff.reference, dropped_leading_frames=0, rig="paper18",
                    scale_to_source=False)
