"""The motion on the user's own character (``[stages.export] skeleton = "target"``): contacts kept at
the character's proportions, root motion in place, characters without animation, refusals, one
read per worker, the character in the cache key. Blender's view of the same results is in
``test_target_blender.py``."""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from mocap.pipeline import StageContext
from mocap.pipeline.contact import horizontal_speed, planted
from mocap.pipeline.errors import ConfigError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinematics import forward_kinematics, skinned_vertices
from mocap.pipeline.registry import reader_for
from mocap.stages.exporter import ExportConfig
from mocap.stages.map import MapConfig, MapStage, load_character, onto_character

from ..conftest import CMU_WALK, DATA, run_cli

KENNEY = DATA / "fbx" / "maya_kenney_character_7700_binary.fbx"
CESIUM = DATA / "gltf" / "CesiumMan.glb"
FIGURE = DATA / "gltf" / "RiggedFigure.glb"
HUMANIK = DATA / "fbx" / "maya_human_ik_6100_ascii.fbx"
TARGETS = [KENNEY, CESIUM, FIGURE, HUMANIK]


@pytest.fixture(scope="module")
def mapped_walk():  # type: ignore[no-untyped-def]
    """The CMU 02_01 walk mapped onto the rig (kinematic: the physics result is checked in Blender)."""
    clip = reader_for(CMU_WALK)(CMU_WALK, ReadOptions(), lambda _: None)[0]
    return MapStage().run({"source": clip}, MapConfig(), StageContext(clip=clip.name, input_path=CMU_WALK, warn=lambda _: None))["rig"]


def _ankles(motion, joints):  # type: ignore[no-untyped-def]
    return forward_kinematics(motion)[0][:, list(joints)]


@pytest.mark.parametrize("path", TARGETS, ids=lambda p: p.name)
def test_planted_feet_stay_planted_on_the_floor_at_the_characters_proportions(path: Path, mapped_walk) -> None:  # type: ignore[no-untyped-def]
    character = load_character(path)
    motion = onto_character(mapped_walk, character)
    assert motion.skeleton is character.bind.skeleton and motion.num_frames == mapped_walk.num_frames
    dt = float(mapped_walk.frame_time_s)
    rig_names = mapped_walk.skeleton.names
    rig_ankles = _ankles(mapped_walk, [rig_names.index("left_foot"), rig_names.index("right_foot")])
    ankles = _ankles(motion, [character.leg("left")[2], character.leg("right")[2]])
    bind = forward_kinematics(character.bind)[0][0]
    for side in range(2):
        down = planted(rig_ankles[:, side], dt)
        assert down.sum() > 0.2 * len(down)  # a walk: the feet are down a good part of the time
        rig_speed = horizontal_speed(rig_ankles[:, side], dt)[down].mean()
        speed = horizontal_speed(ankles[:, side], dt)[down].mean()
        assert speed <= rig_speed + 0.01, (side, speed, rig_speed)
        height = bind[character.leg(("left", "right")[side])[2], 1] - character.floor  # the ankle above the floor, standing
        assert ankles[down, side, 1].min() >= height - 0.01
    # The body travels as the rig does, scaled to the character's legs.
    travel = np.linalg.norm(motion.root_translation_m[-1, [0, 2]] - motion.root_translation_m[0, [0, 2]]) if character.pelvis == 0 else None
    if travel is not None:
        rig_travel = np.linalg.norm(mapped_walk.root_translation_m[-1, [0, 2]] - mapped_walk.root_translation_m[0, [0, 2]])
        assert travel == pytest.approx(rig_travel / character.scale, rel=0.05)
    if motion.mesh is not None:  # the character's skin stands on the floor: never more than a centimetre below
        assert skinned_vertices(motion)[::8, :, 1].min() >= -0.01


def test_in_place_puts_the_travel_on_the_root_bone_above_the_hips(mapped_walk) -> None:  # type: ignore[no-untyped-def]
    character = load_character(KENNEY)  # HipsCtrl above Hips
    assert character.pelvis != 0
    keep = onto_character(mapped_walk, character)
    still = onto_character(mapped_walk, character, root_motion="in_place")
    hips = still.local_translations_m[:, character.pelvis]
    assert np.ptp(hips[:, [0, 2]], axis=0).max() < 0.01  # the hips' own horizontal travel
    root = still.root_translation_m
    assert np.linalg.norm(root[-1, [0, 2]] - root[0, [0, 2]]) > 1.0  # the root bone walks the clip
    body = [j for j in range(len(still.skeleton.names)) if j != 0]  # all but the root bone: the same motion in the world
    np.testing.assert_allclose(forward_kinematics(still)[0][:, body], forward_kinematics(keep)[0][:, body], atol=1e-9)


def test_in_place_without_a_root_bone_keeps_the_hips_over_one_spot(mapped_walk) -> None:  # type: ignore[no-untyped-def]
    character = load_character(CESIUM)  # the hips are the top joint
    assert character.pelvis == 0
    keep = onto_character(mapped_walk, character)
    still = onto_character(mapped_walk, character, root_motion="in_place")
    assert np.ptp(still.root_translation_m[:, [0, 2]], axis=0).max() < 0.01
    assert np.ptp(keep.root_translation_m[:, [0, 2]], axis=0).max() > 1.0
    relative = forward_kinematics(still)[0] - still.root_translation_m[:, None]
    np.testing.assert_allclose(relative, forward_kinematics(keep)[0] - keep.root_translation_m[:, None], atol=1e-9)


def _without_animation(path: Path, out: Path) -> Path:
    """A copy of a GLB with its animations taken out: a character that holds only its bind pose."""
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20 : 20 + length])
    assert document.pop("animations")
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + length :]
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    out.write_bytes(data[:8] + struct.pack("<I", 12 + len(body)) + body)
    return out


def test_a_character_without_animation_is_accepted_and_poses_as_the_animated_file(tmp_path: Path, mapped_walk) -> None:  # type: ignore[no-untyped-def]
    still = _without_animation(CESIUM, tmp_path / "cesium_bind_only.glb")
    with pytest.raises(Exception, match="no animation"):
        reader_for(still)(still, ReadOptions(), lambda _: None)  # as a motion: nothing to read
    inspected = run_cli("inspect", still)
    assert inspected.returncode == 0, inspected.stderr
    assert "no animation: its bind pose only" in inspected.stdout and "maps onto the rig" in inspected.stdout
    ours = onto_character(mapped_walk, load_character(still))
    theirs = onto_character(mapped_walk, load_character(CESIUM))
    np.testing.assert_allclose(forward_kinematics(ours)[0], forward_kinematics(theirs)[0], atol=1e-9)
    assert ours.mesh is not None and ours.mesh.num_vertices == theirs.mesh.num_vertices


# A character must be a humanoid with legs: each of these must be refused, naming the file and why.
NOT_CHARACTERS = [
    (DATA / "gltf" / "Fox" / "Fox.gltf", "no joint has a spine going up and two legs going down"),  # a quadruped
    (DATA / "gltf" / "RiggedSimple.glb", "2 joints"),  # a bending cylinder
]


@pytest.mark.parametrize(("path", "reason"), NOT_CHARACTERS, ids=lambda v: v.name if isinstance(v, Path) else "")
def test_a_target_that_is_not_a_humanoid_is_refused_with_the_reason(path: Path, reason: str, tmp_path: Path) -> None:
    done = run_cli("retarget", CMU_WALK, "-o", tmp_path / "out", "--target", path, "--no-cache")
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert str(path) in line and "cannot be the target character: not a humanoid skeleton" in line and reason in line
    assert "Traceback" not in done.stderr and not (tmp_path / "out" / "cmu_cgspeed_02_01_walk").exists()


def test_target_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="needs stages.export.target"):
        ExportConfig(skeleton="target")
    with pytest.raises(ConfigError, match='expected "target"'):
        ExportConfig(target="hero.fbx")


def test_retarget_maps_and_writes_on_the_character_without_physics(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = run_cli("retarget", CMU_WALK, "-o", out, "--target", CESIUM, "--no-cache", "--set", 'stages.export.formats=["bvh", "glb"]')
    assert done.returncode == 0, done.stderr
    (result,) = json.loads((out / "summary.json").read_text())["results"]
    report = json.loads((out / result["clip"] / "report.json").read_text())
    assert [s["name"] for s in report["stages"]] == ["import", "map", "export"]
    written = reader_for(out / result["clip"] / f"{result['clip']}.glb")(out / result["clip"] / f"{result['clip']}.glb", ReadOptions(), lambda _: None)[0]
    assert written.skeleton.names == load_character(CESIUM).bind.skeleton.names and written.mesh is not None
    bvh = reader_for(out / result["clip"] / f"{result['clip']}.bvh")(out / result["clip"] / f"{result['clip']}.bvh", ReadOptions(), lambda _: None)[0]
    assert bvh.skeleton.names == written.skeleton.names and bvh.num_frames == written.num_frames


class _Opens:
    """Counts the times files in a folder are opened (Linux inotify), from any process. Closes are
    watched too: inotify merges an event into an identical one still unread, so opens alone would
    count one however many came in a row."""

    IN_OPEN = 0x20
    IN_CLOSE_NOWRITE = 0x10

    def __init__(self, folder: Path) -> None:
        self.libc = ctypes.CDLL(None, use_errno=True)
        self.fd = self.libc.inotify_init1(os.O_NONBLOCK)
        assert self.fd >= 0
        assert self.libc.inotify_add_watch(self.fd, str(folder).encode(), self.IN_OPEN | self.IN_CLOSE_NOWRITE) >= 0
        self.counts: dict[str, int] = {}

    def drain(self) -> dict[str, int]:
        while True:
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                return self.counts
            offset = 0
            while offset < len(data):
                _, mask, _, length = struct.unpack_from("iIII", data, offset)
                name = data[offset + 16 : offset + 16 + length].rstrip(b"\0").decode()
                if mask & self.IN_OPEN:
                    self.counts[name] = self.counts.get(name, 0) + 1
                offset += 16 + length

    def close(self) -> None:
        os.close(self.fd)


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_batch_reads_and_maps_the_target_once_per_worker(executor: str, tmp_path: Path) -> None:
    folder = tmp_path / "character"
    folder.mkdir()
    target = folder / "hero.glb"
    shutil.copyfile(CESIUM, target)
    takes = tmp_path / "takes"
    takes.mkdir()
    for i in range(20):
        shutil.copyfile(CMU_WALK, takes / f"take_{i:02d}.bvh")  # 20 inputs (a batch reads each resolved path once)
    opens = _Opens(folder)
    try:
        one = run_cli("retarget", takes / "take_00.bvh", "-o", tmp_path / "one", "--target", target, "--no-cache", "-j", "1")
        assert one.returncode == 0, one.stderr
        single = opens.drain().get("hero.glb", 0)
        opens.counts.clear()
        batch = run_cli("retarget", takes, "-o", tmp_path / "all", "--target", target, "--no-cache", "-j", "2", "--executor", executor)
        assert batch.returncode == 0, batch.stderr
        twenty = opens.drain().get("hero.glb", 0)
    finally:
        opens.close()
    assert json.loads((tmp_path / "all" / "summary.json").read_text())["succeeded"] == 20
    assert single >= 1
    # Read by each process that forks the clips' children (the batch's, or each of the two Dask
    # workers'; the batch process hashes it once more for the cache keys), not by each clip.
    assert twenty <= (single if executor == "local" else 2 * single + 1), (single, twenty)


def test_editing_the_target_recomputes_the_export_and_the_preview_only(tmp_path: Path) -> None:
    folder = tmp_path / "hero"
    shutil.copytree(DATA / "gltf" / "CesiumMan_gltf", folder)
    (gltf,) = folder.glob("*.gltf")
    cache = tmp_path / "cache"
    args = ("run", CMU_WALK, "--target", gltf, "--cache-dir", cache, "--preview", "--set", "stages.preview.width=64", "--set", "stages.preview.height=64",
            "--set", "stages.preview.step=60", "--set", "stages.preview.frames=false")

    def cached_stages(out: Path) -> list[str]:
        done = run_cli(*args[:2], "-o", out, *args[2:])
        assert done.returncode == 0, done.stderr
        (result,) = json.loads((out / "summary.json").read_text())["results"]
        return list(result["cached_stages"])

    assert cached_stages(tmp_path / "first") == []
    assert cached_stages(tmp_path / "again") == ["import", "map", "track", "export", "preview"]
    document = json.loads(gltf.read_text())
    joint = next(n for n in document["nodes"] if "translation" in n and "mesh" not in n and n.get("children"))
    joint["translation"] = [v * 1.01 for v in joint["translation"]]  # the artist moved a joint
    gltf.write_text(json.dumps(document))
    assert cached_stages(tmp_path / "edited") == ["import", "map", "track"]


@pytest.mark.parametrize("path", [KENNEY, CESIUM], ids=lambda p: p.stem)
def test_hands_at_positions_keep_the_rigs_hand_placement_at_the_characters_arm_length(path: Path, mapped_walk) -> None:  # type: ignore[no-untyped-def]
    character = load_character(path)
    free = onto_character(mapped_walk, character)
    held = onto_character(mapped_walk, character, hands="positions")
    rig = forward_kinematics(mapped_walk)[0]
    names = mapped_walk.skeleton.names
    ours, theirs = forward_kinematics(held)[0], forward_kinematics(free)[0]
    arms = [character.limb(f"{side}_arm") for side in ("left", "right")]
    rig_arms = [[names.index(f"{side}_{b}") for b in ("upper_arm", "lower_arm", "hand")] for side in ("left", "right")]

    def span(points, arm):  # type: ignore[no-untyped-def]
        return np.linalg.norm(points[:, arm[1]] - points[:, arm[0]], axis=1) + np.linalg.norm(points[:, arm[2]] - points[:, arm[1]], axis=1)

    ratio = (span(ours, arms[0]) + span(ours, arms[1])) / (span(rig, rig_arms[0]) + span(rig, rig_arms[1]))
    middle, rig_middle = (ours[:, arms[0][0]] + ours[:, arms[1][0]]) / 2, (rig[:, rig_arms[0][0]] + rig[:, rig_arms[1][0]]) / 2
    for arm, rig_arm in zip(arms, rig_arms, strict=True):
        goal = middle + (rig[:, rig_arm[2]] - rig_middle) * ratio[:, None]
        assert np.percentile(np.linalg.norm(ours[:, arm[2]] - goal, axis=1), 95) < 0.01  # the wrist where the rig's is, scaled
        assert np.linalg.norm(theirs[:, arm[2]] - goal, axis=1).mean() > 0.005  # directions alone put it elsewhere
    legs = [j for side in ("left", "right") for j in character.leg(side)]
    np.testing.assert_allclose(ours[:, legs], theirs[:, legs], atol=1e-9)  # the legs are left as they were


def test_in_place_on_the_rig_keeps_the_root_over_its_first_spot(tmp_path: Path) -> None:
    done = run_cli("run", CMU_WALK, "-o", tmp_path, "--no-cache", "--set", 'pipeline.stages=["import", "map", "export"]', "--in-place")
    assert done.returncode == 0, done.stderr
    written = tmp_path / CMU_WALK.stem / f"{CMU_WALK.stem}.bvh"
    motion = reader_for(written)(written, ReadOptions(), lambda _: None)[0]
    assert motion.skeleton.names[0] == "hip"
    assert np.ptp(motion.root_translation_m[:, [0, 2]], axis=0).max() < 0.01
    assert np.ptp(motion.root_translation_m[:, 1]) > 0.01  # the hips still bob
