"""The preview drawing the user's character (``[stages.preview] body = "target"``): MuJoCo deforms
the character's skin as mocap's own linear-blend skinning does, and the rendered frames show the
character (its warm skin colour: red above green, where the floor is grey and the rig's capsules
blue-violet) and no rig."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.pipeline import StageContext
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinematics import skinned_vertices
from mocap.pipeline.registry import reader_for
from mocap.pipeline.rig import load_rig
from mocap.stages.map import MapConfig, MapStage, load_character, onto_character
from mocap.stages.preview.scene import Camera, camera_path, motion_qpos, open_scene
from mocap.stages.preview.skin import bone_poses, skin_of
from mocap.stages.track.body import TO_MUJOCO

from ..conftest import CMU_WALK, run_cli
from .test_preview import character_mask, read_image
from .test_target import HUMANIK, KENNEY


@pytest.fixture(scope="module")
def rig_walk():  # type: ignore[no-untyped-def]
    clip = reader_for(CMU_WALK)(CMU_WALK, ReadOptions(), lambda _: None)[0]
    return MapStage().run({"source": clip}, MapConfig(), StageContext(clip=clip.name, input_path=CMU_WALK, warn=lambda _: None))["rig"]


@pytest.mark.parametrize("path", [KENNEY, HUMANIK], ids=lambda p: p.stem)  # a skinned mesh; a capsule body on a bare skeleton
def test_mujoco_skins_the_character_as_mocap_does(path: Path, rig_walk) -> None:  # type: ignore[no-untyped-def]
    character = load_character(path)
    motion = onto_character(rig_walk, character)
    skin = skin_of(character.bind)
    bones = bone_poses(skin, motion)
    with open_scene(load_rig("paper18"), 64, 64, backend="egl", shadow_size=0, skin=skin) as scene:
        qpos = motion_qpos(scene.character, rig_walk)
        lookat, azimuth = camera_path(qpos, 120.0, Camera())
        for frame in (0, 100, 250):
            scene.render(qpos[frame], lookat[frame], azimuth, Camera(), bones=(bones[0][frame], bones[1][frame]))
            theirs = np.asarray(scene.scene.skinvert).reshape(-1, 3)
            if character.bind.mesh is not None:
                ours = skinned_vertices(motion.frames(frame, frame + 1))[0] @ TO_MUJOCO.T
                np.testing.assert_allclose(theirs, ours, atol=1e-4)
            assert len(theirs) == len(skin.vertices) and np.ptp(theirs[:, 2]) > 1.0  # a standing body


def _skin_pixels(image: np.ndarray) -> float:
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return float(np.mean((r - g > 0.025) & (r - b > 0.05)))


def _rig_pixels(image: np.ndarray) -> float:
    return float(np.mean(character_mask(image)))  # the rig's blue-violet capsules


def test_the_preview_draws_the_character_instead_of_the_rig(tmp_path: Path) -> None:
    common = ("--no-cache", "--preview", "--set", "stages.preview.frames=false", "--set", "stages.preview.contact_sheet=4",
              "--set", 'pipeline.stages=["import", "map", "export", "preview"]')
    done = run_cli("run", CMU_WALK, "-o", tmp_path / "rig", *common)
    assert done.returncode == 0, done.stderr
    done = run_cli("run", CMU_WALK, "-o", tmp_path / "target", "--target", KENNEY, *common)
    assert done.returncode == 0, done.stderr
    sheet = f"{CMU_WALK.stem}/{CMU_WALK.stem}_contact_sheet.png"
    rig, target = read_image(tmp_path / "rig" / sheet), read_image(tmp_path / "target" / sheet)
    assert _rig_pixels(rig) > 0.01 and _skin_pixels(rig) < 0.002
    assert _skin_pixels(target) > 0.01 and _rig_pixels(target) < 0.002
