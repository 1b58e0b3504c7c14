"""The fuzzing suite: deterministic mutations of every corpus file of every format through ``import``
and ``map``, as ``mocap run`` runs them. Every case must end as a read (and mapped or refused) clip
or as a one-line refusal naming the file; none may raise an internal error, crash its process or
hang. The cases that once failed are kept in ``regressions/`` (see its README)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mocap.pipeline.cache import Cache
from mocap.pipeline.config import load_settings
from mocap.pipeline.runner import run_input

from ..conftest import DATA
from .conftest import FIGURES
from .harness import PIPELINE, run_cases
from .mutations import cases

READABLE = (".bvh", ".fbx", ".glb", ".gltf")
CORPUS = sorted(p for p in DATA.rglob("*") if p.suffix.lower() in READABLE)
#: Cases per corpus file: 2,000 in all, about a minute and a half on two cores.
PER_FILE = 80
REGRESSIONS = Path(__file__).with_name("regressions")


def test_the_corpus_has_every_format() -> None:
    assert {p.suffix.lower() for p in CORPUS} == set(READABLE) and len(CORPUS) >= 25


def test_mutated_corpus_files_are_read_or_refused_in_one_line(tmp_path: Path) -> None:
    every = [case for path in CORPUS for case in cases(path, PER_FILE)]
    report = run_cases(every, tmp_path, workers=max(2, min(4, os.cpu_count() or 2)), timeout_s=120.0)
    counts = report.counts()
    FIGURES.update(cases=len(report.outcomes), sources=len(CORPUS), seconds=report.seconds, counts=dict(counts),
                   problems=len(report.problems))
    assert len(report.outcomes) == len(every) >= 2000
    shown = "\n".join(f"{o.kind}: {o.case}: {o.detail}" for o in report.problems[:20])
    assert not report.problems, f"{len(report.problems)} cases went wrong:\n{shown}"
    # The suite reaches both ends: most mutations are refused, and many still read and map.
    assert counts["refused"] > len(every) // 2 and counts["mapped"] > len(every) // 20


# The regressions: how each must end (a fragment of its one-line reason, or None for "reads").
EXPECTED = {
    "frame_time_1e-300.bvh": ":18: Frame Time: expected 1e-05 to 3600 seconds, got '1e-300'",
    "no_motion_section.bvh": "no MOTION section after the hierarchy",
    "node_not_an_object.gltf": "nodes[1]: expected an object, got 5",
    "sampler_index_out_of_range.gltf": "animations[0].channels[0].sampler: expected an index into animations[0].samplers (0 to 0), got 7",
    "sampler_without_output.gltf": "animations[0].samplers[0]: has no 'output'",
    "accessor_index_a_float.gltf": "animations[0].samplers[0].output: expected an index into accessors (0 to 1), got 1.0",
    "component_type_an_object.gltf": "accessors[1].componentType: expected a component type",
    "target_path_a_number.gltf": "animations[0].channels[0].target.path: expected a string, got -1",
    "children_cycle.gltf": "is its own ancestor (the children lists form a cycle)",
    "byte_offset_huge.gltf": "bufferViews[1].byteOffset: expected an integer from 0 to 9007199254740992, got 1000000",
    "translation_nan.gltf": "its JSON does not parse (NaN is not a JSON number)",
    "chunk_length_huge.glb": "GLB chunk 'BIN' at byte 692: length 2147483647 runs past the end of the file (740 bytes)",
    "accessor_count_huge.glb": "accessors[0].count: expected an integer from 0 to 100000000, got 2147483648",
    "rest_rotation_nan.fbx": "rest pose: joint 'Hips' has a transform that is not finite",
    "frame_rate_1e300.fbx": "GlobalSettings: frame rate 1e+300 fps",
    "same_key_times.glb": None,
    "valid_minimal.gltf": None,
    "valid_chain.fbx": None,
}


def test_every_regression_file_is_listed() -> None:
    assert sorted(EXPECTED) == sorted(p.name for p in REGRESSIONS.iterdir() if p.suffix in READABLE)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_a_case_that_once_failed_ends_as_it_must(name: str, tmp_path: Path) -> None:
    path = tmp_path / name
    data = (REGRESSIONS / name).read_bytes()
    if name == "no_motion_section.bvh":
        data += b" " * (1 << 21)  # past 1 MB: read through a memory map
    path.write_bytes(data)
    (result,) = run_input(path, load_settings([], [PIPELINE]), Cache(None), tmp_path / "out", "take")[:1]
    if EXPECTED[name] is None:
        assert result.stage != "import", result.reason  # read (the toy skeletons are then refused by map)
        return
    assert (result.status, result.stage, result.kind) == ("failed", "import", "input"), result.reason
    assert result.reason is not None and "\n" not in result.reason and str(path) in result.reason
    assert EXPECTED[name] in result.reason
