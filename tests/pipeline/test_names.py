"""Names from inside files (take names, animation names) never become paths: a GLB and an FBX whose
takes are named to climb out of OUT, to nest folders, or as names Windows refuses, are written
under safe folder names inside OUT, and the reports show each take's name as the file has it."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from mocap.pipeline.names import MAX_BYTES, safe_component, unique_components

from ..conftest import DATA, run_cli
from ..fuzz.fbx_records import Prop, encode, parse

EVIL = ["../../x", "a/b", "..\\c", "CON", "n" * 300]


def _glb_with_takes(names: list[str]) -> bytes:
    """CesiumMan with its animation once per name."""
    data = (DATA / "gltf" / "CesiumMan.glb").read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20 : 20 + json_length])
    rest = data[20 + json_length :]
    animation = gltf["animations"][0]
    gltf["animations"] = [{**animation, "name": name} for name in names]
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _fbx_with_takes(names: list[str]) -> bytes:
    """The Maya sausage (three takes) with its takes renamed."""
    fbx = parse((DATA / "fbx_skinned" / "maya_game_sausage_7500_binary_combined.fbx").read_bytes())
    stacks = [r for r in fbx.walk() if r.name == b"AnimationStack"]
    assert len(stacks) == len(names) == 3
    for stack, name in zip(stacks, names):
        stack.props[1] = Prop.string(name.encode() + b"\x00\x01AnimStack")
    return encode(fbx)


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("kind", ["glb", "fbx-1", "fbx-2"])
def test_take_names_from_the_file_stay_inside_out_as_safe_folders(kind: str, tmp_path: Path) -> None:
    names = EVIL if kind == "glb" else EVIL[:3] if kind == "fbx-1" else [EVIL[3], EVIL[4], "plain"]
    inputs = tmp_path / "in"
    inputs.mkdir()
    source = inputs / ("evil.glb" if kind == "glb" else "evil.fbx")
    source.write_bytes(_glb_with_takes(names) if kind == "glb" else _fbx_with_takes(names))
    out = tmp_path / "a" / "b" / "c" / "out"
    before = _files(tmp_path)
    result = run_cli("run", source, "-o", out, "--no-cache", "--set", 'pipeline.stages=["import","export"]',
                     "--set", 'stages.export.formats=["bvh","glb"]', cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    created = _files(tmp_path) - before
    assert created and all(out in p.parents for p in created), sorted(str(p) for p in created if out not in p.parents)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["succeeded"] == len(names) and summary["failed"] == 0
    by_take = {r["take"]: r["clip"] for r in summary["results"]}
    assert sorted(by_take) == sorted(f"evil@{n}" for n in names)  # the names as the file has them
    for take, folder in by_take.items():
        assert folder == safe_component(folder) and len(folder.encode()) <= MAX_BYTES
        assert (out / folder).parent == out  # one level under OUT
        assert {p.name for p in (out / folder).iterdir()} >= {f"{folder}.bvh", f"{folder}.glb", "report.json", "report.html"}
        assert json.loads((out / folder / "report.json").read_text())["take"] == take
    assert len(set(by_take.values())) == len(names)


@pytest.mark.parametrize(
    ("name", "safe"),
    [
        ("../../x", "_._.._x"),
        ("a/b", "a_b"),
        ("..\\c", "_._c"),
        ("CON", "_CON"),
        ("nul.txt", "_nul.txt"),
        ("walk", "walk"),
        ("take 1", "take 1"),
        ("..", "__"),
        ("", "clip"),
        ("tab\there", "tab_here"),
        ("ends with a dot.", "ends with a dot"),
        ("Schrittfolge-ü", "Schrittfolge-ü"),
    ],
)
def test_safe_components(name: str, safe: str) -> None:
    assert safe_component(name) == safe
    assert safe_component(safe) == safe  # already safe: unchanged


def test_long_names_keep_their_start_and_stay_apart() -> None:
    a, b = safe_component("x" * 300), safe_component("x" * 299 + "y")
    assert a != b and a.startswith("x" * 100) and len(a.encode()) <= MAX_BYTES
    assert len(safe_component("ü" * 200).encode()) <= MAX_BYTES  # cut on a character boundary
    assert unique_components(["Walk", "walk", "a/b", "a_b"]) == ["Walk", "walk-2", "a_b", "a_b-2"]
