"""Crash isolation: a reader or stage that dies in native code (SIGSEGV, SIGABRT), hangs, or raises
where nothing catches it fails its own input, never the batch, under every executor; ``inspect``
and ``stage`` say so in one line."""

from __future__ import annotations

import json
import os
import signal
import textwrap
import time
from pathlib import Path

import pytest

from mocap.pipeline.isolation import ChildPool, run_child

from ..conftest import DATA, REPO, run_cli

# A format plug-in installed for these tests only (a dist-info folder on PYTHONPATH): readers that
# die the ways native code dies. Workers started by Dask inherit PYTHONPATH, so they have it too.
CRASHERS = """
    import ctypes, os, time
    from mocap.pipeline import Format

    def _abort(path, options, warn):
        os.abort()

    def _segfault(path, options, warn):
        ctypes.string_at(0)  # reads address 0

    def _hang(path, options, warn):
        time.sleep(3600)

    ABORT = Format(name="abort", extensions=(".abort",), description="aborts", read=_abort)
    SEGFAULT = Format(name="segfault", extensions=(".segv",), description="dies of SIGSEGV", read=_segfault)
    HANG = Format(name="hang", extensions=(".hang",), description="never returns", read=_hang)
"""

GOOD = [
    REPO / "configs" / "motions" / "walk.bvh",
    DATA / "bvh" / "bvhtoolbox_walk01.bvh",
    DATA / "bvh" / "cmu_cgspeed_09_03_run.bvh",
    DATA / "fbx" / "07_01_cmu.fbx",
    DATA / "gltf" / "CesiumMan.glb",
]
SKINNED = DATA / "fbx_skinned" / "maya_game_sausage_7500_binary_combined.fbx"
PIPELINE = ["--set", 'pipeline.stages=["import","map","export"]', "--set", 'stages.export.formats=["bvh","glb"]']


@pytest.fixture(scope="module")
def crash_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    site = tmp_path_factory.mktemp("crash_site")
    (site / "mocap_crashers.py").write_text(textwrap.dedent(CRASHERS))
    info = site / "mocap_crashers-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mocap-crashers\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[mocap.converters]\nabort = mocap_crashers:ABORT\nsegfault = mocap_crashers:SEGFAULT\nhang = mocap_crashers:HANG\n"
    )
    return site


def _takes(root: Path, *extra: str) -> Path:
    folder = root / "takes"
    folder.mkdir()
    for path in GOOD:
        (folder / path.name).write_bytes(path.read_bytes())
    for name in extra:
        if name.endswith(".fbx"):
            (folder / name).write_bytes(SKINNED.read_bytes())
        else:
            (folder / name).write_bytes(b"not read: the reader dies first\n")
    return folder


def _clip_files(out: Path) -> dict[str, bytes]:
    """Every file the clips' folders hold but the reports (which carry times)."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.parent != out and p.name not in ("report.json", "report.html")}


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    root = tmp_path_factory.mktemp("clean")
    folder = _takes(root)
    result = run_cli("run", folder, "-o", root / "out", "--no-cache", "-j", "2", *PIPELINE)
    assert result.returncode == 0, result.stderr
    files = _clip_files(root / "out")
    assert len({name.split("/")[0] for name in files}) == 5
    return files


def _check_batch(out: Path, clean: dict[str, bytes], summaries: list[dict]) -> None:  # type: ignore[type-arg]
    results = {r["clip"]: r for s in summaries for r in s["results"]}
    assert sum(1 for r in results.values() if r["status"] == "ok") == 5
    crashed = results["bad_reader"]
    assert (crashed["status"], crashed["stage"]) == ("failed", "import")
    assert crashed["reason"] == "the ABORT reader crashed (SIGABRT)"
    skinned = [r for name, r in results.items() if name.startswith("skinned@")]
    assert skinned and all(r["stage"] == "map" and "not a humanoid skeleton" in r["reason"] for r in skinned)
    assert _clip_files(out) == clean  # the good clips' files, byte for byte; nothing for the bad ones
    report = json.loads((out / "bad_reader" / "report.json").read_text())
    assert report["reason"] == crashed["reason"] and report["kind"] == "crash"


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_reader_that_aborts_fails_its_input_alone(executor: str, crash_site: Path, clean_run: dict[str, bytes], tmp_path: Path) -> None:
    folder = _takes(tmp_path, "bad_reader.abort", "skinned.fbx")
    out = tmp_path / "out"
    result = run_cli("run", folder, "-o", out, "--no-cache", "-j", "2", "--executor", executor, *PIPELINE,
                     env={"PYTHONPATH": str(crash_site)})
    assert result.returncode == 1, result.stderr
    assert "FAILED " + str(folder / "bad_reader.abort") + ": import: the ABORT reader crashed (SIGABRT)" in result.stderr
    assert "Traceback" not in result.stderr
    _check_batch(out, clean_run, [json.loads((out / "summary.json").read_text())])


def test_shards_of_a_batch_with_a_crashing_reader(crash_site: Path, clean_run: dict[str, bytes], tmp_path: Path) -> None:
    folder = _takes(tmp_path, "bad_reader.abort", "skinned.fbx")
    out = tmp_path / "out"
    codes = [run_cli("run", folder, "-o", out, "--no-cache", "--shard", f"{i}/2", *PIPELINE, env={"PYTHONPATH": str(crash_site)}).returncode
             for i in (1, 2)]
    assert sorted(codes) in ([0, 1], [1, 1])  # a shard with a bad input says so; the other may be clean
    _check_batch(out, clean_run, [json.loads((out / f"summary-shard-{i}-of-2.json").read_text()) for i in (1, 2)])


def test_a_segfault_and_a_hang_each_fail_alone_with_their_reason(crash_site: Path, tmp_path: Path) -> None:
    folder = tmp_path / "takes"
    folder.mkdir()
    (folder / "walk.bvh").write_bytes(GOOD[0].read_bytes())
    (folder / "dies.segv").write_bytes(b"x")
    (folder / "stuck.hang").write_bytes(b"x")
    out = tmp_path / "out"
    started = time.monotonic()
    result = run_cli("run", folder, "-o", out, "--no-cache", "-j", "1", "--clip-timeout", "3", *PIPELINE, env={"PYTHONPATH": str(crash_site)})
    assert time.monotonic() - started < 120
    assert result.returncode == 1, result.stderr
    results = {r["clip"]: r for r in json.loads((out / "summary.json").read_text())["results"]}
    assert results["walk"]["status"] == "ok"
    assert results["dies"]["reason"] == "the SEGFAULT reader crashed (SIGSEGV)"
    assert results["stuck"]["reason"] == "the HANG reader ran past the time limit of 3 s (--clip-timeout) and was stopped"


@pytest.mark.parametrize("command", ["inspect", "stage"])
def test_inspect_and_stage_on_a_file_whose_reader_dies_say_so_in_one_line(command: str, crash_site: Path, tmp_path: Path) -> None:
    bad = tmp_path / "take.abort"
    bad.write_bytes(b"x")
    args = ["inspect", bad] if command == "inspect" else ["stage", "import", bad, "-o", tmp_path / "out.mcb"]
    result = run_cli(*args, env={"PYTHONPATH": str(crash_site)})
    assert result.returncode == 1
    assert result.stderr == f"mocap: error: {bad}: import: the ABORT reader crashed (SIGABRT)\n"
    assert not (tmp_path / "out.mcb").exists()


# The isolation module on its own: how each way of dying is told.

def _send_then(action: str):  # type: ignore[no-untyped-def]
    def work(send):  # type: ignore[no-untyped-def]
        send({"kind": "note", "big": "x" * 200_000})  # more than a pipe holds: the parent must read as it goes
        if action == "segv":
            import ctypes
            import faulthandler

            faulthandler.disable()  # pytest's handler would print the child's stack
            ctypes.string_at(0)
        elif action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif action == "exit":
            os._exit(3)
        elif action == "raise":
            raise ValueError("no such thing")
        elif action == "hang":
            time.sleep(60)

    return work


@pytest.mark.parametrize(
    ("action", "described"),
    [
        ("segv", "crashed (SIGSEGV)"),
        ("kill", "was killed (SIGKILL; out of memory?)"),
        ("exit", "exited unexpectedly (status 3)"),
        ("hang", "ran past the time limit of 1 s (--clip-timeout) and was stopped"),
        ("raise", None),
        ("return", None),
    ],
)
def test_a_child_tells_how_it_ended(action: str, described: str | None) -> None:
    messages: list[dict] = []  # type: ignore[type-arg]
    child = run_child(_send_then(action), timeout_s=1.0, on_message=lambda c, m: messages.append(m))
    assert messages[0] == {"kind": "note", "big": "x" * 200_000}
    assert (child.death.describe() if child.death else None) == described
    if action == "raise":
        assert messages[-1]["kind"] == "error" and messages[-1]["error"] == "ValueError: no such thing"


def test_a_pool_runs_children_side_by_side() -> None:
    pool = ChildPool(3)
    started = time.monotonic()
    for k in range(3):
        pool.start(lambda send, k=k: (time.sleep(1.0), send({"k": k})), tag=k)
    seen = []
    while pool.running:
        for _child, message in pool.events():
            if message is not None:
                seen.append(message["k"])
    assert sorted(seen) == [0, 1, 2] and time.monotonic() - started < 2.5
